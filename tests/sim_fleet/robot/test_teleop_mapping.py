"""Relative teleop mapping with a clutch, in isolation and driving the simulated arm."""

from __future__ import annotations

import numpy as np

from sim_fleet.robot import ik
from sim_fleet.robot import teleop_mapping as tm
from sim_fleet.world import World

RNG = np.random.default_rng(3)
GRIPPER = tm.pose_matrix(np.array([0.45, -0.2, 0.95]), np.array([0.0, 0.0, 1.0, 0.0]))


def hand(pos, yaw: float = 0.0) -> np.ndarray:
    return tm.pose_matrix(
        np.asarray(pos, float), np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    )


def test_gripper_moves_as_far_as_the_hand_along_the_same_operator_axes() -> None:
    start = hand([0.1, 0.3, 1.2], yaw=1.2)  # the hand starts turned: directions still hold
    state = tm.begin(start, GRIPPER)
    for _ in range(20):
        step = RNG.normal(size=3) * 0.1
        moved = start.copy()
        moved[:3, 3] += step
        target = tm.robot_target(state, moved)
        assert np.allclose(target[:3, 3] - GRIPPER[:3, 3], step)
        assert np.allclose(target[:3, :3], GRIPPER[:3, :3])


def test_operator_axes_are_rotated_into_robot_axes() -> None:
    facing_robot = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])  # operator faces the robot
    state = tm.begin(hand([0, 0, 0]), GRIPPER, R_w_m=facing_robot)
    target = tm.robot_target(state, hand([0.05, 0.0, 0.02]))
    assert np.allclose(target[:3, 3] - GRIPPER[:3, 3], [-0.05, 0.0, 0.02])


def test_hand_rotation_turns_the_gripper_about_its_grasp_point() -> None:
    state = tm.begin(hand([0.2, 0.0, 1.0]), GRIPPER)
    target = tm.robot_target(state, hand([0.2, 0.0, 1.0], yaw=0.5))
    assert np.allclose(target[:3, 3], GRIPPER[:3, 3])
    turned = ik.orientation_error(tm.pose_parts(target)[1], tm.pose_parts(GRIPPER)[1])
    assert np.allclose(turned, [0.0, 0.0, 0.5])


def test_clutch_recenters_without_a_jump_and_resumes_from_the_new_hand_pose() -> None:
    state = tm.begin(hand([0, 0, 0]), GRIPPER)
    state = tm.clutch_down(state, hand([0.10, 0, 0]))
    held = tm.robot_target(state, hand([0.10, 0, 0]))
    # Re-centre: bring the hand back and turn it while clutched; the target does not move.
    for pos, yaw in [([0.05, 0.02, 0], 0.3), ([-0.1, 0.05, 0.01], np.pi / 2)]:
        assert np.allclose(tm.robot_target(state, hand(pos, yaw)), held)
    state = tm.clutch_up(state, hand([-0.1, 0.05, 0.01], np.pi / 2))
    assert np.allclose(tm.robot_target(state, hand([-0.1, 0.05, 0.01], np.pi / 2)), held)
    # After release, moving the hand along +x still moves the gripper along +x.
    after = tm.robot_target(state, hand([-0.05, 0.05, 0.01], np.pi / 2))
    assert np.allclose(after[:3, 3] - held[:3, 3], [0.05, 0, 0])


def test_clutch_recenters_the_operator_without_moving_the_simulated_gripper() -> None:
    world = World(1)
    frame = world.reset(0)
    gripper = tm.pose_matrix(frame.ee_pos[1], frame.ee_quat[1])
    state = tm.begin(hand([0, 0, 0]), gripper)

    def teleop(hand_positions) -> np.ndarray:
        nonlocal frame
        for pos in hand_positions:
            target = tm.robot_target(state, hand(pos))
            pos_w, quat_w = tm.pose_parts(target)
            world.apply_command(
                0,
                {
                    "pos": np.stack([frame.target_pos[0], pos_w]),
                    "quat": np.stack([frame.target_quat[0], quat_w]),
                },
            )
            world.step()
            frame = world.frame(0)
        return frame.ee_pos[1].copy()

    forward = [[0.1 * s, 0, 0] for s in np.linspace(0, 1, 50)]
    moved = teleop(forward + [[0.1, 0, 0]] * 25)
    assert np.allclose(moved - gripper[:3, 3], [0.1, 0, 0], atol=0.003)
    state = tm.clutch_down(state, hand([0.1, 0, 0]))
    during = teleop([[0.1 - 0.1 * s, 0, 0] for s in np.linspace(0, 1, 50)])
    assert np.linalg.norm(during - moved) < 0.002
    state = tm.clutch_up(state, hand([0, 0, 0]))
    released = teleop([[0, 0, 0]] * 10)
    assert np.linalg.norm(released - moved) < 0.002
    again = teleop([[0.05 * s, 0, 0] for s in np.linspace(0, 1, 25)] + [[0.05, 0, 0]] * 25)
    assert np.allclose(again - moved, [0.05, 0, 0], atol=0.003)
