"""The needs-help detectors on hand-built frame sequences: a clean pick-and-place raises
nothing; each failure raises its own reason at the time its threshold says; an episode gets
one alarm."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from sim_fleet.frames import RobotFrame
from sim_fleet.robot import workcell
from sim_fleet.tasks import TaskProgress, get_task
from sim_fleet.tasks.base import rest_height
from sim_fleet.tasks.needs_help import REASONS, HelpAlarm, HelpConfig, HelpDetector

NAMES = workcell.OBJECT_NAMES
CUBE = NAMES.index("cube")
RIGHT = 1
DT_S = 0.1  # the fleet's detection rate
CUBE_START = np.array([0.50, -0.05, rest_height("cube")])
HOME = np.array([[0.35, 0.25, 0.95], [0.35, -0.25, 0.95]])
OVER_TOTE = np.array([*workcell.TOTE.center_xy, 0.95])
IN_TOTE = np.array([*workcell.TOTE.center_xy, workcell.TOTE.floor_top_z + 0.025])
# Closes the jaw on the 50 mm cube: a 45 mm gap (0.45 of the 2 x 50 mm travel).
GRIP = 0.45


def _frame(
    t_s: float,
    ee: np.ndarray,
    gripper: float,
    cube: np.ndarray,
    target: np.ndarray | None = None,
    clamped: bool = False,
) -> RobotFrame:
    """A pick_place frame: the right arm at ``ee`` (3,), the cube at ``cube`` (3,)."""
    ee_pos = HOME.copy()
    ee_pos[RIGHT] = ee
    target_pos = ee_pos.copy()
    if target is not None:
        target_pos[RIGHT] = target
    objects = np.array([workcell.parking_position(i) for i in range(len(NAMES))], dtype=float)
    objects[CUBE] = cube
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    return RobotFrame(
        t_s=t_s,
        qpos=np.zeros(16),
        qvel=np.zeros(16),
        ee_pos=ee_pos,
        ee_quat=quat,
        gripper=np.array([1.0, gripper]),
        target_pos=target_pos,
        target_quat=quat.copy(),
        object_pos=objects,
        object_quat=np.tile([1.0, 0.0, 0.0, 0.0], (len(NAMES), 1)),
        clamped=np.array([False, clamped]),
    )


def _lerp(a: np.ndarray, b: np.ndarray, w: float) -> np.ndarray:
    return a + (b - a) * min(max(w, 0.0), 1.0)


def clean_pick_place(t_s: float) -> RobotFrame:
    """A good demonstration: reach, grasp, lift, carry, release into the tote (7 s)."""
    above = CUBE_START + np.array([0.0, 0.0, 0.15])
    if t_s < 1.5:  # reach
        return _frame(t_s, _lerp(HOME[RIGHT], CUBE_START, t_s / 1.5), 1.0, CUBE_START)
    if t_s < 2.0:  # close the jaw
        return _frame(
            t_s, CUBE_START, _lerp(np.array(1.0), np.array(GRIP), (t_s - 1.5) / 0.3), CUBE_START
        )
    if t_s < 3.0:  # lift
        pos = _lerp(CUBE_START, above, t_s - 2.0)
        return _frame(t_s, pos, GRIP, pos)
    if t_s < 6.0:  # carry over the tote
        pos = _lerp(above, OVER_TOTE, (t_s - 3.0) / 3.0)
        return _frame(t_s, pos, GRIP, pos)
    return _frame(t_s, OVER_TOTE, 1.0, IN_TOTE)  # released: the cube lies in the tote


def frozen_after(t_s: float, freeze_s: float) -> RobotFrame:
    """The clean episode until ``freeze_s``, then its frame of that moment at time t_s."""
    return dataclasses.replace(clean_pick_place(min(t_s, freeze_s)), t_s=t_s)


def _run(
    episode: Callable[[float], RobotFrame],
    duration_s: float,
    config: HelpConfig | None = None,
    uncertainty: Callable[[float], float | None] = lambda _t: None,
) -> tuple[list[HelpAlarm], HelpDetector, TaskProgress]:
    """Feed ``episode`` at 10 Hz for ``duration_s``; the alarms returned, in order."""
    task = get_task("pick_place")
    detector = HelpDetector(task, NAMES, config)
    progress = TaskProgress(task, NAMES)
    alarms = []
    for t_s in _times(duration_s):
        frame = episode(t_s)
        progress.update(frame)
        alarm = detector.update(frame, progress, uncertainty(t_s))
        if alarm is not None:
            alarms.append(alarm)
    return alarms, detector, progress


def _times(duration_s: float) -> Iterator[float]:
    for k in range(round(duration_s / DT_S) + 1):
        yield round(k * DT_S, 6)


def test_a_clean_episode_raises_nothing_and_succeeds() -> None:
    alarms, detector, progress = _run(clean_pick_place, 8.0)
    assert progress.success
    assert [name for name, _ in progress.completed] == list(get_task("pick_place").subtasks)
    assert alarms == [] and detector.alarm is None


def test_an_object_dropped_mid_carry_raises_object_dropped_once_it_has_settled() -> None:
    on_table = np.array([0.55, -0.2, rest_height("cube")])

    def dropped(t_s: float) -> RobotFrame:
        if t_s < 4.0:
            return clean_pick_place(t_s)
        # The jaw opens mid-carry; the cube lands on the table and the arm carries on.
        return _frame(t_s, _lerp(OVER_TOTE, HOME[RIGHT], t_s - 4.0), 1.0, on_table)

    alarms, detector, _ = _run(dropped, 30.0)
    assert [a.reason for a in alarms] == ["object_dropped"]  # one alarm in 30 s of trouble
    alarm = alarms[0]
    assert alarm.t_s == pytest.approx(4.0 + HelpConfig().settle_s)
    assert "cube fell after a grasp" in alarm.detail
    assert detector.alarm == alarm and alarm.urgency == max(a.urgency for a in [alarm])


def test_an_object_off_the_table_raises_object_dropped_at_once() -> None:
    def knocked_off(t_s: float) -> RobotFrame:
        cube = CUBE_START if t_s < 1.0 else np.array([0.9, 0.1, 0.03])
        return _frame(t_s, _lerp(HOME[RIGHT], CUBE_START, t_s / 1.5), 1.0, cube)

    alarms, _, _ = _run(knocked_off, 5.0)
    assert [(a.reason, a.t_s) for a in alarms] == [("object_dropped", 1.0)]
    assert "left the table" in alarms[0].detail


def test_a_grasp_that_slips_before_the_lift_is_not_a_drop() -> None:
    """A jaw that closes and opens again on the table is a retry, not a drop."""

    def fumbles(t_s: float) -> RobotFrame:
        if t_s < 1.5:
            return clean_pick_place(t_s)
        gripper = GRIP if 1.5 <= t_s < 2.5 else 1.0
        wobble = CUBE_START + np.array([0.0, 0.01 * np.sin(5 * t_s), 0.05])
        return _frame(t_s, wobble, gripper, CUBE_START)

    alarms, _, _ = _run(fumbles, 6.0, HelpConfig(reasons=("object_dropped",)))
    assert alarms == []


def test_frozen_arms_raise_arms_stuck_after_still_s() -> None:
    def frozen(t_s: float) -> RobotFrame:
        return frozen_after(t_s, 1.0)

    alarms, _, _ = _run(frozen, 20.0)
    assert [a.reason for a in alarms] == ["arms_stuck"]
    assert alarms[0].t_s == pytest.approx(1.0 + HelpConfig().still_s)
    assert "not moved" in alarms[0].detail


def test_an_arm_that_cannot_follow_its_target_raises_arms_stuck() -> None:
    def blocked(t_s: float) -> RobotFrame:
        frame = frozen_after(t_s, 1.0)
        if t_s >= 1.0:  # the target goes on down, the grasp point stays (something in the way)
            frame.target_pos[RIGHT] = frame.ee_pos[RIGHT] - [0.0, 0.0, 0.15]
        return frame

    alarms, _, _ = _run(blocked, 10.0)
    assert [(a.reason, a.t_s) for a in alarms] == [("arms_stuck", 1.0 + HelpConfig().track_error_s)]
    assert "right arm stays 0.15 m from its target" in alarms[0].detail


def test_an_object_beyond_the_workspace_raises_out_of_reach() -> None:
    far = np.array([0.93, -0.05, rest_height("cube")])

    def pushed_away(t_s: float) -> RobotFrame:
        cube = CUBE_START if t_s < 1.0 else far
        # The arm keeps moving about, so only the reach detector has something to say.
        ee = CUBE_START + np.array([0.0, 0.05 * np.sin(2 * t_s), 0.1])
        return _frame(t_s, ee, 1.0, cube)

    alarms, _, _ = _run(pushed_away, 10.0)
    assert [(a.reason, a.t_s) for a in alarms] == [("out_of_reach", 2.0)]
    assert "cube at (0.93, -0.05) m is outside" in alarms[0].detail


def test_a_target_clamped_to_the_workspace_raises_out_of_reach() -> None:
    def overreaching(t_s: float) -> RobotFrame:
        ee = _lerp(HOME[RIGHT], CUBE_START, t_s / 1.5) + np.array(
            [0.0, 0.02 * np.sin(3 * t_s), 0.0]
        )
        return _frame(t_s, ee, 1.0, CUBE_START, clamped=t_s >= 0.5)

    alarms, _, _ = _run(overreaching, 5.0)
    assert [(a.reason, a.t_s) for a in alarms] == [("out_of_reach", 1.5)]
    assert "right arm's target is clamped" in alarms[0].detail


def test_no_subtask_within_the_budget_raises_no_progress() -> None:
    def hesitating(t_s: float) -> RobotFrame:
        # Hovers over the cube, moving, never closing the jaw.
        ee = CUBE_START + np.array([0.05 * np.cos(t_s), 0.05 * np.sin(t_s), 0.1])
        return _frame(t_s, ee, 1.0, CUBE_START)

    alarms, _, _ = _run(hesitating, 20.0)
    budget_s = 2.5 * get_task("pick_place").nominal_duration_s / 3 + 2.0
    assert [a.reason for a in alarms] == ["no_progress"]
    assert budget_s < alarms[0].t_s <= budget_s + DT_S + 1e-9
    assert "next: grasp_object" in alarms[0].detail


def test_the_budget_restarts_at_each_subtask() -> None:
    """A grasp at 1.5 s gives the lift its own budget: slow but progressing is not stuck."""

    def slow_after_grasp(t_s: float) -> RobotFrame:
        if t_s < 2.0:
            return clean_pick_place(t_s)
        ee = CUBE_START + np.array([0.0, 0.01 * np.sin(3 * t_s), 0.0])
        return _frame(t_s, ee, GRIP, ee)

    alarms, _, progress = _run(slow_after_grasp, 10.0, HelpConfig(reasons=("no_progress",)))
    assert [name for name, _ in progress.completed] == ["grasp_object"]
    assert alarms == []


def test_lasting_high_uncertainty_raises_policy_unsure_and_a_spike_does_not() -> None:
    config = HelpConfig(uncertainty_threshold=0.3, unsure_s=1.0)

    def spike(t_s: float) -> float:
        return 0.9 if 2.0 <= t_s < 2.5 else 0.1

    assert _run(clean_pick_place, 8.0, config, spike)[0] == []

    alarms, _, _ = _run(clean_pick_place, 8.0, config, lambda t: 0.5 if t >= 3.0 else 0.1)
    assert [(a.reason, a.t_s) for a in alarms] == [("policy_unsure", 4.0)]
    assert "uncertainty 0.500 above 0.300" in alarms[0].detail


def test_only_the_configured_reasons_run() -> None:
    def frozen(t_s: float) -> RobotFrame:
        return frozen_after(t_s, 1.0)

    alarms, _, _ = _run(frozen, 20.0, HelpConfig(reasons=("no_progress",)))
    assert [a.reason for a in alarms] == ["no_progress"]


def test_reset_starts_a_new_episode() -> None:
    _, detector, _ = _run(lambda t: frozen_after(t, 1.0), 10.0)
    assert detector.alarm is not None
    detector.reset()
    fresh = TaskProgress(get_task("pick_place"), NAMES)
    frame = clean_pick_place(0.0)
    fresh.update(frame)
    assert detector.update(frame, fresh) is None and detector.alarm is None


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"reasons": ("no_progress", "tired")}, "unknown reasons ['tired']; valid reasons are"),
        ({"still_s": -1.0}, "still_s must be a finite number >= 0, got -1.0"),
        ({"uncertainty_threshold": float("nan")}, "uncertainty_threshold must be a finite"),
    ],
)
def test_bad_thresholds_are_refused_with_the_value(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        HelpConfig(**changes)


def test_every_reason_has_an_urgency_in_order() -> None:
    from sim_fleet.tasks.needs_help import URGENCY

    assert set(URGENCY) == set(REASONS)
    assert all(0.0 < URGENCY[r] <= 1.0 for r in REASONS)


def test_time_not_watched_does_not_count() -> None:
    """A robot held for 20 s (no frames fed) resumes without an alarm for the wait."""
    task = get_task("pick_place")
    detector = HelpDetector(task, NAMES)
    progress = TaskProgress(task, NAMES)
    resumed = [*_times(1.0), *(t + 21.0 for t in _times(2.0))]
    for t_s in resumed:
        frame = frozen_after(t_s, 1.0) if t_s < 21.0 else clean_pick_place(t_s - 20.0)
        progress.update(frame)
        assert detector.update(frame, progress) is None
