"""Commands are validated before they reach the physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_fleet.robot.commands import InvalidCommandError, RobotCommand, parse_command
from sim_fleet.world import World

GOOD_POS = [[0.5, 0.2, 0.9], [0.5, -0.2, 0.9]]
GOOD_QUAT = [[0, 0, 1, 0], [0, 0, 1, 0]]


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        ({"pos": [[0.5, 0.2, math.nan], GOOD_POS[1]]}, "pos: contains a non-finite number"),
        ({"quat": [[math.inf, 0, 0, 0], GOOD_QUAT[1]]}, "quat: contains a non-finite number"),
        ({"gripper": [0.5, -math.inf]}, "gripper: contains a non-finite number"),
        ({"joints": [[0.0] * 6, [0.0] * 5 + [math.nan]]}, "joints: contains a non-finite"),
        ({"pos": [0.5, 0.2, 0.9]}, r"pos: expected shape \(2, 3\), got \(3,\)"),
        ({"quat": [[1, 0, 0], [1, 0, 0]]}, r"quat: expected shape \(2, 4\)"),
        ({"gripper": [[0.5, 0.5]]}, r"gripper: expected shape \(2,\)"),
        ({"pos": "up"}, "pos: expected numbers"),
        ({"pos": [["a", 0, 0], [0, 0, 0]]}, "pos: expected numbers"),
        ({"quat": [[0, 0, 0, 0], GOOD_QUAT[1]]}, "quat: a quaternion has zero length"),
        ({"gripper": [0.5, 1.5]}, r"gripper: values must lie in \[0, 1\]"),
        ({"joints": [[0.0] * 6] * 2, "pos": GOOD_POS}, "joints cannot be combined"),
        ({"speed": 3}, r"unknown field\(s\) \['speed'\]; valid fields are"),
        ({}, "empty command"),
        ({"active": [True, False]}, "empty command"),
    ],
)
def test_bad_commands_are_refused_with_a_reason(payload, reason) -> None:
    with pytest.raises(InvalidCommandError, match=reason) as caught:
        parse_command(payload)
    assert caught.value.reason == str(caught.value)


def test_valid_command_from_plain_lists_is_accepted_and_quaternions_normalized() -> None:
    command = parse_command({"pos": GOOD_POS, "quat": [[0, 0, 2, 0], [0, 0, 1, 0]]})
    assert command.pos is not None and command.pos.shape == (2, 3)
    assert command.quat is not None
    assert np.allclose(np.linalg.norm(command.quat, axis=1), 1.0)


def test_world_refuses_a_bad_command_and_keeps_the_previous_target() -> None:
    world = World(1)
    world.reset(0)
    world.apply_command(0, {"pos": GOOD_POS, "quat": GOOD_QUAT})
    before = world.controller.target_pos[0].copy()
    with pytest.raises(InvalidCommandError, match="non-finite"):
        world.apply_command(0, RobotCommand(pos=np.full((2, 3), np.nan)))
    assert np.array_equal(world.controller.target_pos[0], before)
    world.step()
    assert np.all(np.isfinite(world.frame(0).qpos))


def test_inactive_arm_keeps_its_target() -> None:
    world = World(1)
    world.reset(0)
    before = world.controller.target_pos[0, 0].copy()
    world.apply_command(0, {"pos": GOOD_POS, "active": [False, True]})
    assert np.array_equal(world.controller.target_pos[0, 0], before)
    assert np.allclose(world.controller.target_pos[0, 1], GOOD_POS[1])
