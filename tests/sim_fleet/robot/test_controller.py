"""Controller behaviour a tutor or policy notices: deadman, workspace clamp, speed limits."""

from __future__ import annotations

import numpy as np
import pytest

from sim_fleet.robot import model
from sim_fleet.robot.controller import ArmMode, ControllerConfig
from sim_fleet.world import World
from tests.sim_fleet.robot.helpers import DOWN, HOME_POS


@pytest.fixture
def world() -> World:
    w = World(1)
    w.reset(0)
    return w


def test_deadman_holds_the_arm_within_200_ms_plus_one_tick(world: World) -> None:
    far = model.home_arm_qpos()
    far[1, 0] -= 1.6  # swing the right shoulder 1.6 rad: over half a second at its speed limit
    for _ in range(5):  # 0.1 s of commands, then the operator goes silent
        world.apply_command(0, {"joints": far})
        world.step()
    last_command_s = world.time_s(0)
    period_s = 1.0 / world.control_hz
    while world.time_s(0) < last_command_s + 0.2 + period_s - 1e-9:
        world.step()
    assert world.controller.holding[0]
    held = world.frame(0)
    yaw_at_hold = held.qpos[8]
    assert yaw_at_hold < model.home_arm_qpos()[1, 0] - 0.3  # it was moving
    for _ in range(50):
        world.step()
    after = world.frame(0)
    # Stopped where the deadman caught it, far short of the last commanded joint target.
    assert np.linalg.norm(after.ee_pos - held.ee_pos, axis=1).max() < 0.02
    assert after.qpos[8] > far[1, 0] + 0.5
    assert np.allclose(after.target_pos, held.target_pos)


def test_deadman_does_not_trigger_while_commands_keep_coming(world: World) -> None:
    for _ in range(40):
        world.apply_command(0, {"gripper": [1.0, 0.5]})
        world.step()
    assert not world.controller.holding[0]


def test_deadman_timeout_is_configurable() -> None:
    world = World(1, config=ControllerConfig(deadman_s=0.5))
    world.reset(0)
    world.apply_command(0, {"gripper": [1.0, 1.0]})
    for _ in range(20):  # 0.4 s
        world.step()
    assert not world.controller.holding[0]
    for _ in range(6):
        world.step()
    assert world.controller.holding[0]


def test_target_outside_the_workspace_is_clamped_and_flagged(world: World) -> None:
    outside = HOME_POS.copy()
    outside[1] = [1.5, -0.2, 0.3]  # beyond reach and below the table
    world.apply_command(0, {"pos": outside, "quat": [DOWN, DOWN]})
    world.step()
    frame = world.frame(0)
    assert frame.clamped.tolist() == [False, True]
    lower, upper = world.controller.workspace_lower[1], world.controller.workspace_upper[1]
    assert np.all(frame.target_pos[1] >= lower) and np.all(frame.target_pos[1] <= upper)
    assert frame.target_pos[1][0] == pytest.approx(upper[0])
    assert frame.target_pos[1][2] == pytest.approx(lower[2])
    world.apply_command(0, {"pos": HOME_POS, "quat": [DOWN, DOWN]})
    world.step()
    assert not world.frame(0).clamped.any()


def test_joint_speed_limits_bound_every_tick(world: World) -> None:
    jump = model.home_arm_qpos()
    jump[:, 0] += 1.0  # a 1 rad jump of both shoulder yaws
    limit = np.asarray(model.ARM_JOINT_SPEED_LIMITS) / world.control_hz
    previous = world.controller.q_cmd[0].copy()
    for _ in range(10):
        world.apply_command(0, {"joints": jump})
        world.step()
        step = np.abs(world.controller.q_cmd[0] - previous)
        assert np.all(step <= limit + 1e-9)
        previous = world.controller.q_cmd[0].copy()


def test_joint_mode_reaches_joint_targets_and_reports_the_pose_as_target(world: World) -> None:
    goal = model.home_arm_qpos()
    goal[0, 0] += 0.3
    for _ in range(50):
        world.apply_command(0, {"joints": goal})
        world.step()
    frame = world.frame(0)
    assert world.controller.mode[0].tolist() == [ArmMode.JOINT, ArmMode.JOINT]
    left_arm = frame.qpos[:6]
    assert np.allclose(left_arm, goal[0], atol=0.01)
    assert np.allclose(frame.target_pos, frame.ee_pos)


def test_controller_config_rejects_bad_values_with_the_value() -> None:
    with pytest.raises(ValueError, match="deadman_s must be positive, got -1"):
        ControllerConfig(deadman_s=-1)
    with pytest.raises(ValueError, match="lower < upper"):
        ControllerConfig(workspace_lower=((1, 1, 1), (1, 1, 1)))
