"""The scripted expert solves every task, and progress detection sees it happen."""

from __future__ import annotations

import numpy as np
import pytest

from sim_fleet.robot import workcell
from sim_fleet.tasks import TASKS, TaskProgress, get_task
from sim_fleet.tasks.expert import ScriptedExpert
from sim_fleet.world import World


def run_expert(world: World, name: str, seed: int, speed: float = 1.0) -> TaskProgress:
    task = get_task(name)
    frame = world.reset(0, name, seed)
    expert = ScriptedExpert(name, world.object_names, speed=speed)
    progress = TaskProgress(task, world.object_names)
    limit_ticks = int(2 * task.nominal_duration_s / speed * world.control_hz)
    for _ in range(limit_ticks):
        world.apply_command(0, expert.next_command(frame))
        world.step()
        frame = world.frame(0)
        progress.update(frame)
        if expert.done:
            break
    return progress


@pytest.fixture(scope="module")
def world() -> World:
    return World(1)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_scripted_expert_solves_the_task_and_every_subtask_is_detected(world, name) -> None:
    task = get_task(name)
    progress = run_expert(world, name, seed=11)
    assert progress.success
    assert progress.done.all()
    names = [subtask for subtask, _ in progress.completed]
    if task.ordered:
        assert names == list(task.subtasks)
    else:
        assert sorted(names) == sorted(task.subtasks)
    times = [t for _, t in progress.completed]
    assert times == sorted(times)
    assert times[-1] < 1.5 * task.nominal_duration_s


def test_a_faster_expert_finishes_sooner(world) -> None:
    slow = run_expert(world, "pick_place", seed=3, speed=1.0)
    fast = run_expert(world, "pick_place", seed=3, speed=2.0)
    assert slow.success and fast.success
    assert fast.completed[-1][1] < 0.7 * slow.completed[-1][1]


def test_nothing_counts_as_done_right_after_reset(world) -> None:
    for name in TASKS:
        frame = world.reset(0, name, seed=2)
        progress = TaskProgress(get_task(name), world.object_names)
        assert progress.update(frame) == []
        assert not progress.success


def test_object_left_next_to_the_tote_is_not_a_success(world) -> None:
    world.reset(0, "pick_place", seed=4)
    task = get_task("pick_place")
    progress = TaskProgress(task, world.object_names)
    in_play = [n for n, p in zip(world.object_names, world.frame(0).object_pos, strict=True)
               if p[0] > 0.1]  # fmt: skip
    beside = np.array([*workcell.TOTE.center_xy, 0.0]) + np.array([0.0, 0.2, 0.0])
    beside[2] = workcell.TABLE_TOP_Z + workcell.OBJECTS_BY_NAME[in_play[0]].half_height_m
    world.place_object(0, in_play[0], beside)
    world.step()
    progress.update(world.frame(0))
    assert not progress.success
    inside = np.array([*workcell.TOTE.center_xy, workcell.TOTE.floor_top_z + 0.03])
    world.place_object(0, in_play[0], inside)
    world.step()
    progress.update(world.frame(0))
    assert progress.success


def test_expert_speed_outside_range_is_refused() -> None:
    with pytest.raises(ValueError, match=r"speed must lie in \[0.5, 2\], got 3"):
        ScriptedExpert("pick_place", speed=3)
