"""A bot's pilot solves tasks in a real `World`, in its style, with its mistakes."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pytest

from bots.messages import MalformedStateError, command_message, frame_from_state
from bots.pilot import Pilot
from bots.style import OperatorStyle
from sim_fleet.frames import RobotFrame
from sim_fleet.tasks import TaskProgress, get_task
from sim_fleet.world import World

MID_RANGE = OperatorStyle(
    speed=1.0,
    transit_gain=1.25,
    approach_gain=0.7,
    reaction_s=0.6,
    pause_rate_hz=0.07,
    pause_max_s=1.2,
    regrasp_probability=0.0,
    wrong_press_probability=0.0,
    failure_probability=0.0,
    press_delay_s=0.4,
)
CUBE_LAYOUT = 11  # pick_place seed whose object is the cube


@dataclass
class Run:
    outcome: str | None
    duration_s: float
    presses: list[tuple[float, str]] = field(default_factory=list)
    closings: int = 0
    pilot: Pilot | None = None
    progress: TaskProgress | None = None


def state_of(frame: RobotFrame) -> dict[str, object]:
    """A ``state`` message carrying `frame`, with the fields the shard publishes."""
    return {
        "type": "state",
        "t_s": frame.t_s,
        "seq": 1,
        "t_client": 0.0,
        "qpos": frame.qpos.tolist(),
        "ee_pos": frame.ee_pos.ravel().tolist(),
        "ee_quat": frame.ee_quat.ravel().tolist(),
        "target_pos": frame.target_pos.ravel().tolist(),
        "target_quat": frame.target_quat.ravel().tolist(),
        "gripper": frame.gripper.tolist(),
        "object_pos": frame.object_pos.ravel().tolist(),
        "object_quat": frame.object_quat.ravel().tolist(),
        "clamped": frame.clamped.tolist(),
    }


def drive(
    world: World, task: str, style: OperatorStyle, layout_seed: int, episode_seed: int = 0
) -> Run:
    """Run one episode: the pilot sees frames rebuilt from state messages at 30 Hz."""
    frame = world.reset(0, task, layout_seed)
    pilot = Pilot(task, style, np.random.default_rng(episode_seed))
    progress = TaskProgress(get_task(task), world.object_names)
    run = Run(None, 0.0, pilot=pilot, progress=progress)
    next_command_s, last_gripper = 0.0, np.ones(2)
    while frame.t_s < pilot.time_limit_s + 1.0:
        if frame.t_s >= next_command_s:
            next_command_s += 1.0 / 30.0
            action = pilot.step(frame_from_state(state_of(frame)))
            world.apply_command(0, action.command)
            gripper = action.command.gripper
            assert gripper is not None
            run.closings += int(np.sum((last_gripper > 0.05) & (gripper < 0.01)))
            last_gripper = gripper
            if action.subtask is not None:
                run.presses.append((frame.t_s, action.subtask))
            if action.outcome is not None:
                run.outcome, run.duration_s = action.outcome, frame.t_s
                return run
        world.step()
        frame = world.frame(0)
        progress.update(frame)
    raise AssertionError("the pilot never finished the episode")


@pytest.fixture(scope="module")
def world() -> World:
    return World(1)


def test_a_mid_range_operator_solves_pick_place_and_presses_each_subtask(world: World) -> None:
    run = drive(world, "pick_place", MID_RANGE, CUBE_LAYOUT)
    assert run.outcome == "success"
    assert run.progress is not None and run.progress.success
    assert [name for _, name in run.presses] == list(get_task("pick_place").subtasks)
    # Each press follows the sim's own detection of that subtask by about the press delay.
    for (pressed_s, name), (detected_name, detected_s) in zip(
        run.presses, run.progress.completed, strict=True
    ):
        assert name == detected_name
        assert 0.3 <= pressed_s - detected_s <= 0.6
    assert run.duration_s < 3 * get_task("pick_place").nominal_duration_s


def test_a_slow_operator_takes_longer_than_a_fast_one(world: World) -> None:
    slow = drive(world, "pick_place", dataclasses.replace(MID_RANGE, speed=0.6), CUBE_LAYOUT)
    fast = drive(world, "pick_place", dataclasses.replace(MID_RANGE, speed=1.7), CUBE_LAYOUT)
    assert slow.outcome == fast.outcome == "success"
    assert fast.duration_s < 0.6 * slow.duration_s


def test_a_fumbled_grasp_is_redone_and_the_episode_still_succeeds(world: World) -> None:
    fumbler = dataclasses.replace(MID_RANGE, regrasp_probability=0.3)
    run = next(
        r
        for r in (drive(world, "pick_place", fumbler, CUBE_LAYOUT, seed) for seed in range(10))
        if r.pilot is not None and r.pilot.fumbles
    )
    assert run.outcome == "success"
    # The jaw closed on nothing once per fumble, then on the object.
    assert run.pilot is not None and run.closings == run.pilot.fumbles + 1


def test_an_operator_who_gives_up_finishes_with_failure_at_the_planned_time(
    world: World,
) -> None:
    quitter = dataclasses.replace(MID_RANGE, failure_probability=0.15)
    seed = next(
        s
        for s in range(200)
        if Pilot("pick_place", quitter, np.random.default_rng(s)).plan.give_up_at_s is not None
    )
    run = drive(world, "pick_place", quitter, CUBE_LAYOUT, seed)
    assert run.pilot is not None and run.pilot.plan.give_up_at_s is not None
    assert run.outcome == "failure"
    assert run.duration_s == pytest.approx(run.pilot.plan.give_up_at_s, abs=0.05)


def test_an_early_press_names_a_subtask_before_it_is_done(world: World) -> None:
    hasty = dataclasses.replace(MID_RANGE, wrong_press_probability=0.15)
    seed = next(
        s
        for s in range(200)
        if Pilot("pick_place", hasty, np.random.default_rng(s)).plan.early_press_at_s is not None
    )
    run = drive(world, "pick_place", hasty, CUBE_LAYOUT, seed)
    assert run.progress is not None
    detected = dict(run.progress.completed)
    early = [(t, name) for t, name in run.presses if t < detected.get(name, float("inf"))]
    assert len(early) == 1
    assert sorted(name for _, name in run.presses) == sorted(get_task("pick_place").subtasks)


def test_frames_rebuilt_from_state_messages_match_the_world(world: World) -> None:
    frame = world.reset(0, "pick_place", 4)
    rebuilt = frame_from_state(state_of(frame))
    for name in ("ee_pos", "ee_quat", "gripper", "target_pos", "object_pos", "object_quat"):
        np.testing.assert_allclose(getattr(rebuilt, name), getattr(frame, name))
    assert rebuilt.t_s == frame.t_s and rebuilt.qvel.shape == frame.qpos.shape
    broken = state_of(frame)
    broken["ee_pos"] = [0.0] * 5
    with pytest.raises(MalformedStateError, match="ee_pos"):
        frame_from_state(broken)
    del broken["ee_pos"]
    with pytest.raises(MalformedStateError, match="no 'ee_pos'"):
        frame_from_state(broken)


def test_command_messages_follow_the_protocol(world: World) -> None:
    frame = world.reset(0, "pick_place", 4)
    action = Pilot("pick_place", MID_RANGE, np.random.default_rng(0)).step(frame)
    message = command_message(action.command, seq=5, t_client_ms=1234.5)
    assert message["type"] == "command" and message["kind"] == "target"
    assert message["seq"] == 5 and message["t_client"] == 1234.5
    assert np.shape(message["pos"]) == (2, 3) and np.shape(message["quat"]) == (2, 4)
    assert np.shape(message["gripper"]) == (2,)
