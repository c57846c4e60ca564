"""Needs-help detectors: when a robot running a policy should get a supervisor's attention.

A `HelpDetector` follows one episode frame by frame (any rate; 10 Hz on the fleet, with
subtask detection) and raises at most one `HelpAlarm` per episode, for the first of these
reasons to hold:

- ``object_dropped``: an object fell after a grasp (held, lifted, released and not in a
  container once it settled), or left the table.
- ``arms_stuck``: a task arm stays far from its commanded target (blocked, overloaded), or
  the task arms and grippers have not moved for a while although the task is not done.
- ``out_of_reach``: an object still to handle lies outside every task arm's workspace, or a
  task arm's target stays clamped to the workspace.
- ``no_progress``: no subtask completed within the task's budget per subtask.
- ``policy_unsure``: the policy's uncertainty (sample spread) stays above a threshold.

Pure: reads only `RobotFrame`s, the episode's `TaskProgress` and the uncertainty of the
policy's latest chunk. Thresholds live in `HelpConfig`. Durations are counted on the
frames fed: a caller that stops feeding a robot (held, taken over) pauses its detectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from sim_fleet.frames import ARMS, RobotFrame
from sim_fleet.robot import workcell
from sim_fleet.robot.controller import ControllerConfig
from sim_fleet.tasks.base import Scene, Task, TaskProgress

__all__ = ["REASONS", "HelpAlarm", "HelpConfig", "HelpDetector", "subtask_budget_s"]

REASONS = ("object_dropped", "arms_stuck", "out_of_reach", "no_progress", "policy_unsure")
# How urgent each reason is in [0, 1] (1 most): a dropped object or a blocked arm will not
# come right by itself; a slow or unsure policy may.
URGENCY = {
    "object_dropped": 0.9,
    "arms_stuck": 0.8,
    "out_of_reach": 0.7,
    "no_progress": 0.5,
    "policy_unsure": 0.4,
}


@dataclass(frozen=True)
class HelpConfig:
    """Thresholds of the detectors; times in [s], distances in [m].

    Attributes:
        reasons: the detectors that run (a subset of `REASONS`).
        subtask_budget_factor: a subtask may take this many times its nominal share of the
            task (``nominal_duration_s / len(subtasks)``) ...
        subtask_budget_slack_s: ... plus this, before ``no_progress``.
        hold_min_s: an object must have been held this long to count as grasped.
        lift_m: ... and lifted this high above its resting height.
        settle_s: after a release, time for the object to land before it is judged.
        off_table_m: an object this far below the table top has left the table.
        reach_margin_m: how far outside a workspace box an object may lie (the grasp point
            need not reach the object's centre).
        out_of_reach_s: how long an object stays out of reach, or a target clamped.
        track_error_m: target-to-grasp-point distance that counts as not following.
        track_error_s: how long an arm may not follow its target.
        still_m: grasp-point travel that counts as motion.
        still_gripper: gripper opening change (of [0, 1]) that counts as motion.
        still_s: how long the task arms may stand still while the task is not done.
        uncertainty_threshold: policy uncertainty above which the policy is unsure.
        unsure_s: how long the uncertainty stays above the threshold.
        max_gap_s: a gap between two frames fed counts as at most this long, so time the
            caller did not watch (a robot held, taken over) never adds up to an alarm.
    """

    reasons: tuple[str, ...] = REASONS
    subtask_budget_factor: float = 2.5
    subtask_budget_slack_s: float = 2.0
    hold_min_s: float = 0.3
    lift_m: float = 0.02
    settle_s: float = 0.6
    off_table_m: float = 0.05
    reach_margin_m: float = 0.02
    out_of_reach_s: float = 1.0
    track_error_m: float = 0.08
    track_error_s: float = 1.0
    still_m: float = 0.01
    still_gripper: float = 0.05
    still_s: float = 3.0
    uncertainty_threshold: float = 0.25
    unsure_s: float = 1.0
    max_gap_s: float = 0.5

    def __post_init__(self) -> None:
        unknown = [r for r in self.reasons if r not in REASONS]
        if unknown:
            raise ValueError(f"unknown reasons {unknown}; valid reasons are {list(REASONS)}")
        for spec in fields(self):
            value = getattr(self, spec.name)
            if spec.name != "reasons" and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{spec.name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class HelpAlarm:
    """Why a robot needs help.

    Attributes:
        reason: one of `REASONS`.
        t_s: episode time of the alarm in [s].
        detail: what was seen, for the supervisor.
        urgency: in [0, 1], 1 the most urgent.
    """

    reason: str
    t_s: float
    detail: str
    urgency: float


def subtask_budget_s(task: Task, config: HelpConfig) -> float:
    """How long in [s] one subtask may take before ``no_progress``."""
    share_s = task.nominal_duration_s / max(1, len(task.subtasks))
    return config.subtask_budget_factor * share_s + config.subtask_budget_slack_s


# Times are sums of float ticks: 4.6 - 4.0 must count as the 0.6 s it is.
_EPS_S = 1e-6


class _Lasting:
    """How long a condition has held without a break, in [s] of episode time (rounded
    up by `_EPS_S`, so a tick-exact duration reaches its threshold)."""

    __slots__ = ("since",)

    def __init__(self) -> None:
        self.since: float | None = None

    def update(self, holds: bool, t_s: float) -> float:
        if not holds:
            self.since = None
            return 0.0
        if self.since is None:
            self.since = t_s
        return t_s - self.since + _EPS_S


class HelpDetector:
    """Follows one episode of one robot and raises at most one alarm.

    Args:
        task: the episode's task.
        object_names: names of the rows of RobotFrame.object_pos.
        config: thresholds; `HelpConfig()` by default.
        workspace: the controller settings whose workspace boxes bound the arms' reach.

    Attributes:
        alarm: the episode's alarm once raised, else None.
    """

    def __init__(
        self,
        task: Task,
        object_names: tuple[str, ...],
        config: HelpConfig | None = None,
        workspace: ControllerConfig | None = None,
    ) -> None:
        self.task = task
        self.object_names = object_names
        self.config = config or HelpConfig()
        box = workspace or ControllerConfig()
        arms = [ARMS.index(arm) for arm in task.arms]
        self._arms = np.array(arms)
        self._lower = np.asarray(box.workspace_lower, dtype=float)[arms, :2]
        self._upper = np.asarray(box.workspace_upper, dtype=float)[arms, :2]
        self._budget_s = subtask_budget_s(task, self.config)
        self._on = frozenset(self.config.reasons)
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self.alarm: HelpAlarm | None = None
        # The detectors' clock [s]: episode time, with gaps between frames capped.
        self._clock_s = 0.0
        self._last_t_s: float | None = None
        self._progress_at_s = 0.0
        self._completed = 0
        self._seen: set[str] = set()  # objects out on the workcell this episode
        self._held_since: dict[str, float] = {}
        self._grasped: set[str] = set()  # held long enough and lifted
        self._released_at: dict[str, float] = {}
        self._unreachable = _Lasting()
        self._clamped = _Lasting()
        self._off_target = _Lasting()
        self._unsure = _Lasting()
        self._anchor_pos: np.ndarray | None = None
        self._anchor_gripper: np.ndarray | None = None
        self._moved_at = 0.0

    def update(
        self, frame: RobotFrame, progress: TaskProgress, uncertainty: float | None = None
    ) -> HelpAlarm | None:
        """Feed one frame, after ``progress.update(frame)``; the alarm if one is raised now.

        Args:
            frame: the robot's state (a `FrameBatch` row: ``batch.frame(row)``).
            progress: the episode's subtask progress, already updated with ``frame``.
            uncertainty: the uncertainty of the policy's latest chunk (None: not known).

        Returns:
            The episode's alarm on the frame that raises it; None on every other frame,
            and on every frame after the alarm or after success.
        """
        if self.alarm is not None or progress.success:
            return None
        if self._last_t_s is not None:
            self._clock_s += min(max(frame.t_s - self._last_t_s, 0.0), self.config.max_gap_s)
        self._last_t_s = frame.t_s
        t_s = self._clock_s
        if len(progress.completed) != self._completed:
            self._completed = len(progress.completed)
            self._progress_at_s = t_s
        scene = Scene(frame, self.object_names)
        for name in self.task.objects:
            if name not in self._seen and scene.in_play(name):
                self._seen.add(name)
        found = None
        on = self._on
        # Object and arm checks keep their own state, so each runs on every frame.
        dropped = self._object_dropped(scene, t_s) if "object_dropped" in on else None
        stuck = self._arms_stuck(frame, t_s) if "arms_stuck" in on else None
        unreachable = self._out_of_reach(scene, frame, t_s) if "out_of_reach" in on else None
        unsure = self._policy_unsure(uncertainty, t_s) if "policy_unsure" in on else None
        slow = self._no_progress(progress, t_s) if "no_progress" in on else None
        for reason, detail in (
            ("object_dropped", dropped),
            ("arms_stuck", stuck),
            ("out_of_reach", unreachable),
            ("no_progress", slow),
            ("policy_unsure", unsure),
        ):
            if detail is not None:
                found = HelpAlarm(reason, frame.t_s, detail, URGENCY[reason])
                break
        self.alarm = found
        return found

    # ------------------------------------------------------------------ the detectors

    def _object_dropped(self, scene: Scene, t_s: float) -> str | None:
        cfg = self.config
        for name in self.task.objects:
            if name not in self._seen:
                continue  # parked for this task
            pos = scene.pos(name)
            if pos[2] < workcell.TABLE_TOP_Z - cfg.off_table_m:
                return f"the {name} left the table"
            if scene.held(name):
                since = self._held_since.setdefault(name, t_s)
                if t_s - since + _EPS_S >= cfg.hold_min_s and scene.lifted(name, cfg.lift_m):
                    self._grasped.add(name)
                self._released_at.pop(name, None)
                continue
            self._held_since.pop(name, None)
            if name in self._grasped:
                self._grasped.discard(name)
                self._released_at[name] = t_s
            released = self._released_at.get(name)
            if released is not None and t_s - released + _EPS_S >= cfg.settle_s:
                del self._released_at[name]
                if not any(box.contains(pos) for box in workcell.CONTAINERS):
                    x, y, z = pos
                    return f"the {name} fell after a grasp, at ({x:.2f}, {y:.2f}, {z:.2f}) m"
        return None

    def _arms_stuck(self, frame: RobotFrame, t_s: float) -> str | None:
        cfg, arms = self.config, self._arms
        error = np.linalg.norm(frame.target_pos[arms] - frame.ee_pos[arms], axis=-1)
        worst = int(np.argmax(error))
        lasted = self._off_target.update(bool(error[worst] > cfg.track_error_m), t_s)
        if lasted >= cfg.track_error_s:
            arm = ARMS[arms[worst]]
            return f"the {arm} arm stays {error[worst]:.2f} m from its target for {lasted:.1f} s"
        pos, gripper = frame.ee_pos[arms], frame.gripper[arms]
        if (
            self._anchor_pos is None
            or self._anchor_gripper is None
            or np.max(np.linalg.norm(pos - self._anchor_pos, axis=-1)) > cfg.still_m
            or np.max(np.abs(gripper - self._anchor_gripper)) > cfg.still_gripper
        ):
            self._anchor_pos, self._anchor_gripper = pos.copy(), gripper.copy()
            self._moved_at = t_s
        still_s = t_s - self._moved_at + _EPS_S
        if still_s >= cfg.still_s:
            return f"the arms have not moved for {still_s:.1f} s"
        return None

    def _out_of_reach(self, scene: Scene, frame: RobotFrame, t_s: float) -> str | None:
        cfg = self.config
        away: str | None = None
        for name in self.task.objects:
            if name not in self._seen:
                continue
            pos = scene.pos(name)
            if pos[2] < workcell.TABLE_TOP_Z - cfg.off_table_m:
                continue  # off the table: `_object_dropped` says so
            if scene.held(name) or any(box.contains(pos) for box in workcell.CONTAINERS):
                continue
            outside = np.maximum(self._lower - pos[:2], pos[:2] - self._upper)
            if np.all(np.max(outside, axis=-1) > cfg.reach_margin_m):
                away = name
                break
        lasted = self._unreachable.update(away is not None, t_s)
        if away is not None and lasted >= cfg.out_of_reach_s:
            x, y, _ = scene.pos(away)
            return f"the {away} at ({x:.2f}, {y:.2f}) m is outside the arms' workspace"
        clamped = frame.clamped[self._arms]
        lasted = self._clamped.update(bool(np.any(clamped)), t_s)
        if lasted >= cfg.out_of_reach_s:
            arm = ARMS[self._arms[int(np.argmax(clamped))]]
            return f"the {arm} arm's target is clamped to its workspace for {lasted:.1f} s"
        return None

    def _no_progress(self, progress: TaskProgress, t_s: float) -> str | None:
        waited_s = t_s - self._progress_at_s
        if waited_s <= self._budget_s:
            return None
        pending = [n for n, done in zip(self.task.subtasks, progress.done, strict=True) if not done]
        waiting = f"; next: {pending[0]}" if pending else ""
        return f"no subtask done for {waited_s:.1f} s (budget {self._budget_s:.1f} s){waiting}"

    def _policy_unsure(self, uncertainty: float | None, t_s: float) -> str | None:
        cfg = self.config
        high = uncertainty is not None and uncertainty > cfg.uncertainty_threshold
        lasted = self._unsure.update(high, t_s)
        if high and lasted >= cfg.unsure_s:
            return (
                f"uncertainty {uncertainty:.3f} above {cfg.uncertainty_threshold:.3f} "
                f"for {lasted:.1f} s"
            )
        return None
