"""Batched subtask and success checks give exactly what the per-robot checks give: on random
scenes near every threshold, on random episodes of mixed tasks (latching, order, times), and
on the scripted experts' episodes in the physics."""

from __future__ import annotations

import numpy as np
import pytest

from sim_fleet.frames import FrameBatch
from sim_fleet.robot import workcell
from sim_fleet.robot.model import FINGER_TRAVEL_M
from sim_fleet.tasks import TASKS, Scene, Task, TaskProgress, get_task
from sim_fleet.tasks.base import rest_height, update_progresses
from sim_fleet.tasks.expert import ScriptedExpert
from sim_fleet.tasks.scene_batch import SceneBatch
from sim_fleet.world import World

NAMES = workcell.OBJECT_NAMES


def _object_position(
    rng: np.random.Generator, name: str, ee_pos: np.ndarray, mode: int
) -> np.ndarray:
    """(3,) a position of object ``name`` in [m] near one of the checks' thresholds."""
    obj = workcell.OBJECTS_BY_NAME[name]
    if mode == 0:  # parked behind the robot
        return np.array(workcell.parking_position(NAMES.index(name)))
    if mode == 1:  # on the table, maybe just behind the in-play line
        return np.array([rng.uniform(0.05, 0.7), rng.uniform(-0.4, 0.4), rest_height(name)])
    if mode in (2, 3):  # about a container's walls, floor and rim
        box = workcell.CONTAINERS[mode - 2]
        half = np.array(box.inner_half_xy) * rng.uniform(0.8, 1.2, size=2)
        xy = np.array(box.center_xy) + half * rng.choice([-1.0, 1.0], size=2) * rng.random(2)
        z = rng.uniform(workcell.TABLE_TOP_Z - 0.02, box.rim_z + 0.02)
        return np.array([xy[0], xy[1], z])
    # Near a grasp point, about the reach, maybe lifted about 5 cm.
    reach_m = max(obj.half_size) + 0.015
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    pos = ee_pos[rng.integers(2)] + direction * reach_m * rng.uniform(0.0, 1.2)
    if mode == 5:
        pos[2] = rest_height(name) + rng.uniform(0.03, 0.07)
    return pos  # type: ignore[no-any-return]


def _gripper(rng: np.random.Generator) -> float:
    """A gripper opening in [0, 1], often close to some object's grasp gap limits."""
    if rng.random() < 0.3:
        return float(rng.random())
    obj = workcell.OBJECTS[rng.integers(len(workcell.OBJECTS))]
    lowest = max(0.5 * obj.grasp_width_m, obj.grasp_width_m - 0.025)
    highest = 2.0 * max(obj.half_size[0], obj.half_size[1]) + 0.008
    gap_m = rng.uniform(lowest - 0.005, highest + 0.005)
    return float(np.clip(gap_m / (2.0 * FINGER_TRAVEL_M), 0.0, 1.0))


def random_frames(rng: np.random.Generator, n: int, t_s: np.ndarray | None = None) -> FrameBatch:
    """n random frames whose objects and grippers sit near the checks' thresholds."""
    ee_pos = rng.uniform((0.3, -0.45, 0.72), (0.7, 0.45, 1.0), size=(n, 2, 3))
    # A third of the frames have every object about one container (all packed, say).
    modes = [
        [int(rng.integers(2, 4))] * len(NAMES)
        if rng.random() < 0.3
        else rng.integers(6, size=len(NAMES)).tolist()
        for _ in range(n)
    ]
    object_pos = np.array(
        [
            [_object_position(rng, name, ee_pos[j], modes[j][k]) for k, name in enumerate(NAMES)]
            for j in range(n)
        ]
    )
    gripper = np.array([[_gripper(rng), _gripper(rng)] for _ in range(n)])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 2, 1))
    return FrameBatch(
        t_s=rng.uniform(0.0, 30.0, size=n) if t_s is None else t_s,
        qpos=np.zeros((n, 16)),
        qvel=np.zeros((n, 16)),
        ee_pos=ee_pos,
        ee_quat=quat,
        gripper=gripper,
        target_pos=ee_pos.copy(),
        target_quat=quat.copy(),
        object_pos=object_pos,
        object_quat=np.tile([1.0, 0.0, 0.0, 0.0], (n, len(NAMES), 1)),
        clamped=np.zeros((n, 2), dtype=bool),
    )


def per_robot_checks(task: Task, frames: FrameBatch) -> tuple[np.ndarray, np.ndarray]:
    """The reference: `Scene` per frame, the task's per-frame conditions and success."""
    holds, success = [], []
    for j in range(len(frames.t_s)):
        scene = Scene(frames.frame(j), NAMES)
        holds.append(task.subtask_conditions(scene))
        success.append(task.is_success(scene))
    return np.array(holds, dtype=bool), np.array(success, dtype=bool)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_batched_checks_equal_the_per_robot_checks_on_random_scenes(name) -> None:
    task = get_task(name)
    rng = np.random.default_rng(17)
    seen_holds = np.zeros(len(task.subtasks), dtype=bool)
    seen_success = False
    for _ in range(40):
        frames = random_frames(rng, 50)
        holds, success = task.batch_checks(SceneBatch(frames, NAMES))
        want_holds, want_success = per_robot_checks(task, frames)
        np.testing.assert_array_equal(holds, want_holds)
        np.testing.assert_array_equal(success, want_success)
        # The generic row-by-row fallback a task without its own batch gets.
        fallback = Task.batch_checks(task, SceneBatch(frames, NAMES))
        np.testing.assert_array_equal(fallback[0], want_holds)
        np.testing.assert_array_equal(fallback[1], want_success)
        seen_holds |= want_holds.any(axis=0)
        seen_success |= bool(want_success.any())
    # The scenes reach every condition, so the comparison means something.
    assert seen_holds.all() and seen_success


def test_batched_grasp_test_equals_the_per_robot_one_for_every_object_and_arm() -> None:
    rng = np.random.default_rng(3)
    frames = random_frames(rng, 400)
    grasped = SceneBatch(frames, NAMES).grasped()
    for j in range(400):
        scene = Scene(frames.frame(j), NAMES)
        want = [[scene.held_by(name, arm) for arm in ("left", "right")] for name in NAMES]
        np.testing.assert_array_equal(grasped[j], want)
    assert grasped.any() and not grasped.all()


def test_batched_episodes_latch_exactly_like_per_robot_progress() -> None:
    """Random episodes of mixed tasks: same subtasks, same order, same times, same success."""
    rng = np.random.default_rng(5)
    n = 24
    tasks = [get_task(sorted(TASKS)[j % len(TASKS)]) for j in range(n)]
    batched = [TaskProgress(task, NAMES) for task in tasks]
    reference = [TaskProgress(task, NAMES) for task in tasks]
    t_s = np.zeros(n)
    counts: set[int] = set()
    successes: set[bool] = set()
    for _ in range(300):
        t_s = t_s + 0.1
        frames = random_frames(rng, n, t_s.copy())
        newly = update_progresses(batched, frames)
        for j in range(n):
            assert newly[j] == reference[j].update(frames.frame(j))
            assert batched[j].completed == reference[j].completed
            np.testing.assert_array_equal(batched[j].done, reference[j].done)
            assert batched[j].success is reference[j].success
        counts.update(len(p.completed) for p in reference)
        successes.update(p.success for p in reference)
    # No, partial and whole completions, with and without success, all happened.
    assert counts == {0, 1, 2, 3, 4} and successes == {False, True}


def test_no_progress_to_update_returns_nothing() -> None:
    frames = random_frames(np.random.default_rng(0), 1)
    assert update_progresses([], frames) == []


def test_batched_checks_follow_the_experts_in_the_physics() -> None:
    """Every task solved by its scripted expert, one robot each, checked at 10 Hz both ways."""
    names = sorted(TASKS)
    world = World(len(names))
    frames = [world.reset(i, name, seed=7) for i, name in enumerate(names)]
    experts = [ScriptedExpert(name, world.object_names) for name in names]
    batched = [TaskProgress(get_task(name), world.object_names) for name in names]
    reference = [TaskProgress(get_task(name), world.object_names) for name in names]
    ticks = int(1.5 * max(get_task(name).nominal_duration_s for name in names) * world.control_hz)
    for tick in range(ticks):
        for i, expert in enumerate(experts):
            world.apply_command(i, expert.next_command(frames[i]))
        world.step()
        frames = [world.frame(i) for i in range(len(names))]
        if tick % 5:
            continue
        rows = list(range(len(names)))
        newly = update_progresses(batched, world.frame_batch(rows))
        for i in rows:
            assert newly[i] == reference[i].update(frames[i])
            assert batched[i].completed == reference[i].completed
            assert batched[i].success is reference[i].success
    assert all(p.success and p.done.all() for p in batched)
