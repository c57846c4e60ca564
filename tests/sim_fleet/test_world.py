"""The World: frames, resets, stepping K robots, and a grasp that survives a move."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim_fleet.robot import workcell
from sim_fleet.tasks import UnknownTaskError
from sim_fleet.world import World
from tests.sim_fleet.robot.helpers import drive, glide, grasp_and_lift


def test_frame_fills_every_field_with_consistent_shapes() -> None:
    world = World(2)
    frame = world.reset(1, "pack_items", seed=0)
    n_joints, n_objects = len(world.joint_names), len(world.object_names)
    assert n_joints == 16 and n_objects == len(workcell.OBJECTS)
    shapes = {
        "qpos": (n_joints,),
        "qvel": (n_joints,),
        "ee_pos": (2, 3),
        "ee_quat": (2, 4),
        "gripper": (2,),
        "target_pos": (2, 3),
        "target_quat": (2, 4),
        "object_pos": (n_objects, 3),
        "object_quat": (n_objects, 4),
        "clamped": (2,),
    }
    for field, shape in shapes.items():
        value = getattr(frame, field)
        assert value.shape == shape, field
        assert np.all(np.isfinite(value)), field
    assert frame.t_s == 0.0
    assert np.allclose(frame.gripper, 1.0)
    assert np.allclose(np.linalg.norm(frame.ee_quat, axis=1), 1.0)


def test_frame_ee_is_the_grasp_point_between_the_fingers() -> None:
    world = World(1)
    frame = world.reset(0)
    d = world.data(0)
    for a, arm in enumerate(("left", "right")):
        pads = (d.geom(f"{arm}_pad_a").xpos + d.geom(f"{arm}_pad_b").xpos) / 2
        approach = d.site(f"{arm}_grasp").xmat.reshape(3, 3)[:, 2]
        offset = frame.ee_pos[a] - pads
        along = offset @ approach
        # On the jaw's centre line, within the pads' length and short of their tips.
        assert np.linalg.norm(offset - along * approach) < 1e-6
        assert 0.0 < along < world.model.geom(f"{arm}_pad_a").size[0]
        assert np.allclose(frame.ee_pos[a], d.site(f"{arm}_grasp").xpos)


def test_step_advances_every_robot_by_one_control_period() -> None:
    world = World(3, control_hz=50)
    for i in range(3):
        world.reset(i, "pick_place", seed=i)
    for _ in range(5):
        world.step()
    assert [world.time_s(i) for i in range(3)] == pytest.approx([0.1] * 3)
    batch = world.frame_batch([2, 0, 1])
    for row, i in enumerate([2, 0, 1]):
        single = world.frame(i)
        for field in ("qpos", "ee_pos", "object_pos", "target_quat"):
            assert np.array_equal(getattr(batch.frame(row), field), getattr(single, field))


def test_reset_is_reproducible_per_seed_and_robots_are_independent() -> None:
    world = World(2)
    a = world.reset(0, "pack_items", seed=9)
    b = world.reset(1, "pack_items", seed=9)
    assert np.array_equal(a.object_pos, b.object_pos)
    c = world.reset(1, "pack_items", seed=10)
    assert not np.allclose(a.object_pos, c.object_pos)
    for _ in range(3):
        world.step()
    assert np.allclose(world.frame(0).object_pos, a.object_pos, atol=1e-3)


def test_unused_objects_are_parked_away_from_the_workcell() -> None:
    world = World(1)
    frame = world.reset(0, "handover", seed=0)
    for name, pos in zip(world.object_names, frame.object_pos, strict=True):
        assert (pos[0] > 0.3) == (name == "bar")


def test_reset_rejects_an_unknown_task_listing_the_valid_ones() -> None:
    world = World(1)
    with pytest.raises(UnknownTaskError, match="valid tasks are"):
        world.reset(0, "juggle")


def test_control_period_must_be_a_whole_number_of_physics_steps() -> None:
    with pytest.raises(ValueError, match="not a whole number"):
        World(1, control_hz=33)


def test_grasped_object_stays_in_the_gripper_through_a_fast_move() -> None:
    world = World(1)
    world.reset(0)
    cube = world.object_names.index("cube")
    frame = grasp_and_lift(world, arm=1, name="cube", xy=(0.50, -0.05), lift_m=0.15)
    held_offset = frame.object_pos[cube] - frame.ee_pos[1]
    start = frame.target_pos[1].copy()
    end = start + np.array([0.1, -0.25, 0.05])
    glide(world, 1, start, end, 0.0, ticks=25)  # ~1.1 m/s
    frame = drive(world, 1, end, 0.0, ticks=25)
    assert np.linalg.norm(frame.object_pos[cube] - frame.ee_pos[1] - held_offset) < 0.005
    assert frame.object_pos[cube][2] > workcell.TABLE_TOP_Z + 0.15


def test_resting_objects_fall_asleep_and_cost_no_contacts() -> None:
    world = World(1)
    world.reset(0, "pack_items", seed=1)
    for _ in range(25):
        world.step()
    d = world.data(0)
    asleep = [
        d.tree_asleep[world.model.body_treeid[world.model.body(name).id]] >= 0
        for name in world.object_names
    ]
    assert all(asleep)
    assert d.ncon == 0
    assert mujoco.mjtSleepState.mjS_ASLEEP.value in set(d.body_awake)


def test_a_resting_robot_holds_exactly_while_its_clock_runs_and_then_steps_on() -> None:
    world = World(2, control_hz=100.0)
    world.reset(0, "pick_place", seed=1)
    world.reset(1, "pick_place", seed=1)
    world.set_pose_target(0, "left", world.frame(0).ee_pos[0] + [0.0, 0.0, 0.05])
    before = world.frame(1)
    for _ in range(20):
        for _ in world.step_in_groups([[0], [1]], resting={1}):
            pass
    held = world.frame(1)
    assert np.array_equal(held.qpos, before.qpos) and np.array_equal(held.ee_pos, before.ee_pos)
    assert held.t_s == pytest.approx(0.2) and world.time_s(1) == pytest.approx(0.2)
    # The robot stepped beside it moved; once awake the resting one follows a new target.
    assert world.frame(0).ee_pos[0, 2] > before.ee_pos[0, 2] + 0.01
    world.set_pose_target(1, "left", before.ee_pos[0] + [0.0, 0.0, 0.05])
    for _ in range(20):
        world.step()
    awake = world.frame(1)
    assert awake.ee_pos[0, 2] > before.ee_pos[0, 2] + 0.01 and awake.t_s == pytest.approx(0.4)
    # Poses read at a tick boundary still match qpos after the rest.
    d = world.data(1)
    mujoco.mj_kinematics(world.model, d)
    assert np.allclose(d.site_xpos[world._site_slice], awake.ee_pos)


def test_frames_read_in_groups_match_each_robots_physics_state() -> None:
    world = World(4, control_hz=100.0)
    for i in range(4):
        world.reset(i, "pick_place", seed=i)
    world.set_pose_target(1, "left", np.array([0.35, 0.3, 0.95]))
    for _ in range(3):
        for _group in world.step_in_groups([[2, 0], [3, 1]], resting={3}):
            pass
    site = world.model.site("left_grasp").id
    for i in range(world.n_robots):
        d = world.data(i)
        frame = world.frame(i)
        assert frame.t_s == d.time
        np.testing.assert_array_equal(frame.qpos, d.qpos[: len(world.joint_names)])
        np.testing.assert_array_equal(frame.qvel, d.qvel[: len(world.joint_names)])
        np.testing.assert_array_equal(frame.ee_pos[0], d.site_xpos[site])
        expected = np.zeros(4)
        mujoco.mju_mat2Quat(expected, d.site_xmat[site])
        expected *= np.sign(expected[0]) or 1.0
        np.testing.assert_allclose(frame.ee_quat[0], expected, atol=1e-12)
        assert (frame.ee_quat[:, 0] >= 0.0).all()
    batch = world.frame_batch([1, 3])
    assert batch.t_s.tolist() == [world.time_s(1), world.time_s(3)]
    np.testing.assert_array_equal(batch.qpos[0], world.frame(1).qpos)


def test_a_batch_tick_steps_each_robot_exactly_as_plain_mujoco_calls_would() -> None:
    world = World(3, control_hz=100.0)
    for i in range(3):
        world.reset(i, "pick_place", seed=i)
        world.set_pose_target(i, "left", world.frame(i).ee_pos[0] + [0.02 * i, 0.03, 0.04])
    for _ in range(5):
        world.step()
    before = [world.data(i) for i in range(3)]
    for _group in world.step_in_groups([[1], [2, 0]]):
        pass
    for i, d in enumerate(before):
        after = world.data(i)
        d.ctrl[:] = after.ctrl  # what the tick's IK commanded
        mujoco.mj_step2(world.model, d)
        mujoco.mj_step1(world.model, d)
        assert d.time == after.time == world.time_s(i)
        np.testing.assert_array_equal(d.qpos, after.qpos)
        np.testing.assert_array_equal(d.qvel, after.qvel)
        np.testing.assert_array_equal(d.site_xpos[world._site_slice], world.frame(i).ee_pos)


def test_a_driven_robot_beside_resting_ones_holds_when_its_commands_stop() -> None:
    world = World(3, control_hz=100.0)
    for i in range(3):
        world.reset(i, "pick_place", seed=i)
    start = world.frame(1).ee_pos[0].copy()
    target = start + np.array([0.0, 0.0, 0.2])
    world.set_pose_target(1, "left", target)
    assert not world.controller.holding[1]
    for _ in range(30):  # 0.3 s of silence, past the 0.2 s deadman
        for _group in world.step_in_groups([[0, 1, 2]], resting={0, 2}):
            pass
    held = world.frame(1)
    # The deadman took the target back to where the arm was when the silence ran out.
    assert world.controller.holding[1]
    assert held.ee_pos[0, 2] > start[2] + 0.01
    assert not np.allclose(held.target_pos[0], target)
    stopped = held.ee_pos[0].copy()
    for _ in range(20):
        for _group in world.step_in_groups([[0, 1, 2]], resting={0, 2}):
            pass
    assert np.linalg.norm(world.frame(1).ee_pos[0] - stopped) < 0.01  # it holds
    assert world.frame(0).t_s == pytest.approx(0.5) and world.frame(2).t_s == pytest.approx(0.5)
