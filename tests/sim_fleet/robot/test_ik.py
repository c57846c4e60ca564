"""IK maths against invariants, and convergence on the real model."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim_fleet.robot import ik, model
from sim_fleet.world import World
from tests.sim_fleet.robot.helpers import DOWN, drive

RNG = np.random.default_rng(7)


def random_quats(n: int) -> np.ndarray:
    return ik.quat_normalize(RNG.normal(size=(n, 4)))


def test_quaternion_and_matrix_conversions_round_trip() -> None:
    quats = random_quats(200)
    back = ik.mat_to_quat(ik.quat_to_mat(quats))
    # q and -q are the same rotation; both sides are normalized to w >= 0.
    assert np.allclose(back, quats, atol=1e-9)


def test_orientation_error_rotates_current_onto_target() -> None:
    current, target = random_quats(100), random_quats(100)
    err = ik.orientation_error(target, current)
    assert np.all(np.linalg.norm(err, axis=-1) <= np.pi + 1e-9)
    moved = ik.quat_multiply(ik.rotvec_to_quat(err), current)
    assert np.allclose(ik.quat_normalize(moved), ik.quat_normalize(target), atol=1e-9)


def test_limit_joint_step_scales_uniformly_to_the_tightest_joint() -> None:
    dq = np.array([0.4, -0.1, 0.05, 0.0, 0.2, 0.0])
    limited = ik.limit_joint_step(dq, np.full(6, 0.1))
    assert np.max(np.abs(limited)) == pytest.approx(0.1)
    assert np.allclose(limited / np.linalg.norm(limited), dq / np.linalg.norm(dq))


def test_clamp_to_box_flags_only_points_outside() -> None:
    pos = np.array([[0.5, 0.0, 1.0], [2.0, 0.0, 1.0]])
    clamped, flags = ik.clamp_to_box(pos, np.zeros(3), np.ones(3) * 1.5)
    assert flags.tolist() == [False, True]
    assert np.allclose(clamped[1], [1.5, 0.0, 1.0])


def test_site_jacobian_matches_finite_differences() -> None:
    m = model.build_model()
    d = mujoco.MjData(m)
    d.qpos[:6] = model.home_arm_qpos()[0]
    site = m.site("left_grasp").id
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, site)
    # The batched hinge Jacobian the world uses agrees with MuJoCo's ...
    hinge = ik.hinge_jacobian(d.xaxis[:6], d.xanchor[:6], d.site_xpos[site])
    assert np.allclose(hinge, np.vstack([jacp[:, :6], jacr[:, :6]]), atol=1e-12)
    # ... and both agree with finite differences of the grasp point.
    base = d.site_xpos[site].copy()
    eps = 1e-6
    for j in range(6):
        d.qpos[j] += eps
        mujoco.mj_kinematics(m, d)
        assert np.allclose((d.site_xpos[site] - base) / eps, jacp[:, j], atol=1e-5)
        d.qpos[j] -= eps


TARGETS = [
    ((0.55, 0.10, 0.80), 0.0),
    ((0.45, 0.30, 0.76), 0.5),
    ((0.65, -0.05, 0.90), -0.4),
    ((0.35, 0.25, 1.10), 1.0),
]


@pytest.mark.parametrize(("pos", "yaw"), TARGETS)
def test_dls_ik_converges_below_2_mm_on_the_kinematic_model(pos, yaw) -> None:
    m = model.build_model()
    d = mujoco.MjData(m)
    site = m.site("left_grasp").id
    limits = np.asarray(model.ARM_JOINT_RANGES)
    q = model.home_arm_qpos()[0]
    target_quat = ik.quat_multiply(np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]), DOWN)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(60):
        d.qpos[:6] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, jacr, site)
        jac = np.vstack([jacp[:, :6], jacr[:, :6]])
        ee_quat = ik.mat_to_quat(d.site_xmat[site].reshape(3, 3))
        q, _ = ik.ik_joint_update(
            q, q, jac, d.site_xpos[site].copy(), ee_quat, np.array(pos), target_quat,
            limits[:, 0], limits[:, 1], np.full(6, 0.05),
        )  # fmt: skip
    d.qpos[:6] = q
    mujoco.mj_kinematics(m, d)
    assert np.linalg.norm(d.site_xpos[site] - pos) < 0.002
    ee_quat = ik.mat_to_quat(d.site_xmat[site].reshape(3, 3))
    assert np.linalg.norm(ik.orientation_error(target_quat, ee_quat)) < 0.01


def test_simulated_arm_settles_within_2_mm_of_its_target() -> None:
    world = World(1)
    world.reset(0)
    target = np.array([0.55, -0.10, 0.85])
    frame = drive(world, arm=1, pos=target, gripper=1.0, ticks=75)
    assert np.linalg.norm(frame.ee_pos[1] - target) < 0.002
    assert np.linalg.norm(ik.orientation_error(DOWN, frame.ee_quat[1])) < 0.01
