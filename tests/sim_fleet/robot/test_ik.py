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


# Reference formulas: the plain numpy versions the batched IK must reproduce.
def _ref_quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _ref_quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    q = np.where(q[..., :1] < 0.0, -q, q)
    v = q[..., 1:]
    sin_half = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    return v * np.where(sin_half > 1e-9, angle / np.maximum(sin_half, 1e-12), 2.0)


def _ref_orientation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    return _ref_quat_to_rotvec(_ref_quat_multiply(target, current * [1.0, -1.0, -1.0, -1.0]))


def _ref_hinge_jacobian(axes: np.ndarray, anchors: np.ndarray, point: np.ndarray) -> np.ndarray:
    linear = np.cross(axes, point[..., None, :] - anchors)
    return np.swapaxes(np.concatenate([linear, axes], axis=-1), -1, -2)


def _ref_dls_step(jac: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    jjt = jac @ np.swapaxes(jac, -1, -2) + damping**2 * np.eye(jac.shape[-2])
    return (np.swapaxes(jac, -1, -2) @ np.linalg.solve(jjt, err[..., None]))[..., 0]


def _ref_limit_joint_step(dq: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    ratio = np.max(np.abs(dq) / max_step, axis=-1, keepdims=True)
    return dq / np.maximum(ratio, 1.0)


def _ref_ik_joint_update(q_cmd, q_meas, jac, ee_pos, ee_quat, target_pos, target_quat,
                         lower, upper, max_step, damping, iterations):  # fmt: skip
    base_err = np.concatenate(
        [target_pos - ee_pos, _ref_orientation_error(target_quat, ee_quat)], axis=-1
    )
    q_new = q_cmd
    for _ in range(iterations):
        err = base_err - (jac @ (q_new - q_meas)[..., None])[..., 0]
        q_trial = q_new + _ref_dls_step(jac, err, damping)
        q_new = np.clip(q_cmd + _ref_limit_joint_step(q_trial - q_cmd, max_step), lower, upper)
    return q_new, base_err - (jac @ (q_new - q_meas)[..., None])[..., 0]


def _near(a: np.ndarray, b: np.ndarray, quats: int) -> np.ndarray:
    """(quats, 4) unit quaternions within small rotations of b, some with the sign flipped."""
    del a
    tiny = RNG.normal(size=(quats, 3)) * RNG.choice([0.0, 1e-12, 1e-9, 1e-6, 0.3], (quats, 1))
    near = _ref_quat_multiply(ik.rotvec_to_quat(tiny), b)
    return near * RNG.choice([-1.0, 1.0], (quats, 1))


def test_batched_kernels_equal_the_reference_formulas() -> None:
    axes = RNG.normal(size=(40, 2, 6, 3))
    anchors, point = RNG.normal(size=(40, 2, 6, 3)), RNG.normal(size=(40, 2, 3))
    jac = ik.hinge_jacobian(axes, anchors, point)
    np.testing.assert_allclose(jac, _ref_hinge_jacobian(axes, anchors, point), atol=1e-12)
    current = random_quats(400)
    target = np.concatenate([random_quats(200), _near(None, current[200:], 200)])
    half_turns = np.array([[0.0, 1.0, 0.0, 0.0], [-0.0, 0.0, 0.6, 0.8], [1.0, 0.0, 0.0, 0.0]])
    for q in (target, 3.0 * target, half_turns):
        np.testing.assert_allclose(ik.quat_to_rotvec(q), _ref_quat_to_rotvec(q), atol=1e-12)
    np.testing.assert_allclose(
        ik.orientation_error(target, current), _ref_orientation_error(target, current), atol=1e-12
    )
    err = RNG.normal(size=(40, 2, 6))
    np.testing.assert_allclose(
        ik.dls_step(jac, err, 0.03), _ref_dls_step(jac, err, 0.03), atol=1e-12
    )
    max_step = np.abs(RNG.normal(size=(2, 6))) * 0.1
    np.testing.assert_allclose(
        ik.limit_joint_step(err, max_step), _ref_limit_joint_step(err, max_step), atol=1e-12
    )


@pytest.mark.parametrize("iterations", [1, 3])
def test_ik_joint_update_equals_the_reference_on_a_fleet_batch(iterations: int) -> None:
    world = World(6, control_hz=100.0)
    for i in range(6):
        world.reset(i, "pick_place", seed=i)
    frames = [world.frame(i) for i in range(6)]
    ee_pos = np.stack([f.ee_pos for f in frames])
    ee_quat = np.stack([f.ee_quat for f in frames])
    q_meas = np.stack([f.qpos[world._arm_qadr] for f in frames])
    jac = ik.hinge_jacobian(
        world._xaxis[:, world._arm_jnt], world._xanchor[:, world._arm_jnt], world._ee_pos
    )
    c = world.controller
    args = (
        q_meas + RNG.normal(size=q_meas.shape) * 0.01,
        q_meas,
        jac,
        ee_pos,
        ee_quat,
        ee_pos + RNG.normal(size=ee_pos.shape) * 0.1,
        _near(None, ee_quat.reshape(-1, 4), 12).reshape(6, 2, 4),
        c.joint_lower,
        c.joint_upper,
        c.max_step,
        0.03,
        iterations,
    )
    q_new, residual = ik.ik_joint_update(*args)
    q_ref, residual_ref = _ref_ik_joint_update(*args)
    np.testing.assert_allclose(q_new, q_ref, atol=1e-12, rtol=0)
    np.testing.assert_allclose(residual, residual_ref, atol=1e-12, rtol=0)
