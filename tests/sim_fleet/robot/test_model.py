"""The Sonny model: reach, cameras, collision filtering and the 5 kg payload."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim_fleet.frames import ARMS
from sim_fleet.robot import model, workcell
from sim_fleet.world import World
from tests.sim_fleet.robot.helpers import drive, grasp_and_lift


@pytest.fixture(scope="module")
def mj() -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = model.build_model()
    return m, mujoco.MjData(m)


def test_each_arm_reaches_about_900_mm_from_the_shoulder(mj) -> None:
    m, d = mj
    d.qpos[:] = m.qpos0  # zero joint angles: both arms straight out
    mujoco.mj_kinematics(m, d)
    for arm in ARMS:
        reach = np.linalg.norm(d.site(f"{arm}_grasp").xpos - d.body(f"{arm}_shoulder").xpos)
        assert reach == pytest.approx(0.9, abs=0.05)


def test_model_has_two_six_dof_arms_one_gripper_actuator_each_and_three_cameras(mj) -> None:
    m, _ = mj
    for arm in ARMS:
        arm_joints = [f"{arm}_{j}" for j in model.ARM_JOINTS]
        assert all(m.joint(name).type == mujoco.mjtJoint.mjJNT_HINGE for name in arm_joints)
        gripper_actuators = [
            m.actuator(i).name for i in range(m.nu) if m.actuator(i).name.endswith("gripper")
        ]
        assert f"{arm}_gripper" in gripper_actuators
    assert m.nu == 2 * (6 + 1)
    cameras = {m.camera(i).name for i in range(m.ncam)}
    assert cameras == set(model.CAMERA_NAMES)
    # Fingers are coupled by tendons: one drives their mean, one keeps them symmetric.
    tendons = {m.tendon(i).name for i in range(m.ntendon)}
    assert tendons == {f"{arm}_{t}" for arm in ARMS for t in ("gripper", "finger_sync")}


def test_arm_links_never_collide_even_when_the_arms_cross() -> None:
    world = World(1)
    world.reset(0)
    # Both grasp points meet in the middle, so upper arms and forearms overlap.
    world.apply_command(
        0, {"pos": [[0.45, -0.05, 0.95], [0.45, 0.05, 0.95]], "quat": [[0, 0, 1, 0]] * 2}
    )
    for _ in range(50):
        world.step()
    d = world.data(0)
    robot_bodies = {world.model.body(f"{a}_{b}").id for a in ARMS for b in ("upper_arm", "forearm")}
    touching = {
        int(world.model.geom_bodyid[g]) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)
    }
    assert not touching & robot_bodies


def test_both_fingers_close_symmetrically_on_an_off_centre_object() -> None:
    world = World(1)
    world.reset(0)
    frame = grasp_and_lift(world, arm=1, name="cube", xy=(0.50, -0.05), lift_m=0.10)
    finger_a, finger_b = frame.qpos[14], frame.qpos[15]
    assert abs(finger_a - finger_b) < 0.001
    # The cube is 50 mm wide; the soft contacts give a few millimetres.
    assert 2 * finger_a == pytest.approx(0.05, abs=0.008)


def test_five_kg_payload_is_lifted_and_held() -> None:
    world = World(1)
    world.reset(0)
    heavy = world.object_names.index("heavy_box")
    start_z = workcell.TABLE_TOP_Z + workcell.OBJECTS_BY_NAME["heavy_box"].half_height_m
    frame = grasp_and_lift(world, arm=1, name="heavy_box", xy=(0.52, -0.12), lift_m=0.15)
    lifted = frame.ee_pos[1].copy()
    frame = drive(world, 1, frame.target_pos[1], 0.0, ticks=100)  # hold 2 s
    box = frame.object_pos[heavy]
    assert box[2] > start_z + 0.13
    # The box stays in the grasp: no sag relative to the fingers while held.
    assert np.linalg.norm(frame.ee_pos[1] - lifted) < 0.005
    assert np.linalg.norm(box - frame.ee_pos[1]) < 0.02


def test_head_camera_looks_at_the_table(mj) -> None:
    m, d = mj
    mujoco.mj_kinematics(m, d)
    cam = d.camera("head_cam")
    view_dir = -cam.xmat.reshape(3, 3)[:, 2]
    to_table = np.array([0.55, 0.0, workcell.TABLE_TOP_Z]) - cam.xpos
    cos = view_dir @ to_table / np.linalg.norm(to_table)
    assert cos > 0.99
