"""The hidden ground truth of an episode: its quality from what the simulator knows, and the
moments worth a thumbs up or down. Pure functions over arrays and plain dicts, no I/O.

Bot labelers judge episodes through a noise model around this truth, and a ranking of
episodes (from labels, or a reward model) can be scored against it. Everything it reads is
in the registry's episode summary (``backend.episodes.ingest``) and the replay payload
(``backend.replay.payload``), so anyone with API access computes the same number.

**Moments** (`track_moments`), from the recorded gripper openings (T, 2) and object
positions (T, m, 3):

- a *close* is a stretch where a jaw's opening falls below ``CLOSED_BELOW`` until it rises
  above ``OPEN_ABOVE`` again (hysteresis, so sensor noise is not a regrasp);
- a close is a *grasp* when an object within ``REACH_M`` of that arm's commanded target
  (when targets are given) moved at least ``MOVE_M`` while the jaw stayed closed (lifted or
  carried); otherwise, once the jaw reopens, it is a *fumble* (closed on nothing, or the
  object did not come along). A close still shut at the end of the episode that moved
  nothing is left undecided;
- a grasp is *clean* when it is the arm's first try: no fumble of that arm since its
  previous grasp;
- a *drop* is an object falling faster than ``DROP_SPEED_M_S`` with no jaw opening in the
  ``RELEASE_WINDOW_S`` before (a release into a container opens the jaw first).

**Quality** (`quality_from_factors`), in [0, 10]::

    q = 10 · C · max(0, 1 − P)
    C = 1                                  if the simulator detected success
        0.5 · subtasks_done / subtask_count otherwise (partial credit, at most half)
    P = 0.30 · min(1, max(0, duration_s / nominal_s − 1) / 2)     slower than nominal
      + 0.10 · min(fumbles, 3)                                    fumbled grasps
      + 0.15 · min(drops, 2)                                      drops
      + 0.30 · idle_fraction                                      time spent still
      + 0.15 · min(1, max(0, path_length_m / typical_path_m − 1)) detours

so q never decreases with success or subtasks done and never increases with duration,
fumbles, drops, idle fraction or path length. ``typical_path_m`` is the end-effector path
of the scripted expert at 1× (``TYPICAL_PATH_M``); a task without one skips the path term.

**Subtask quality** (`subtask_qualities`): 0 for a subtask the simulator did not detect;
otherwise ``10 · max(0, 1 − P_k)`` with ``P_k = 0.40 · fumbles_k + 0.50 · drops_k +
0.30 · min(1, max(0, span_k / (nominal_s / n) − 1) / 2)``, where the moments and the span
are those between the previous detection (or the start) and this one (n subtasks).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "TYPICAL_PATH_M",
    "EpisodeTruth",
    "Moment",
    "QualityFactors",
    "assess_episode",
    "episode_quality",
    "quality_from_factors",
    "subtask_qualities",
    "thumbs_moments",
    "track_moments",
]

MAX_QUALITY = 10.0
# End-effector path (both arms) of the scripted expert at 1× in [m], per task.
TYPICAL_PATH_M: dict[str, float] = {"pick_place": 1.3, "handover": 2.1, "pack_items": 5.5}

OPEN_ABOVE = 0.8
CLOSED_BELOW = 0.7
MOVE_M = 0.03
REACH_M = 0.15
DROP_SPEED_M_S = 0.5
RELEASE_WINDOW_S = 0.5
# A jaw whose opening grew by this much within the release window was opening.
RELEASE_OPENING = 0.05
# Falls closer together than this in [s] are one drop.
DROP_MERGE_S = 0.5

# Weights of the penalty terms (see the module docstring).
W_TIME, W_FUMBLE, W_DROP, W_IDLE, W_PATH = 0.30, 0.10, 0.15, 0.30, 0.15
MAX_FUMBLES, MAX_DROPS = 3, 2
FAILURE_CREDIT = 0.5
W_SUB_FUMBLE, W_SUB_DROP, W_SUB_TIME = 0.40, 0.50, 0.30

MomentKind = Literal["clean_grasp", "grasp", "fumble", "drop"]


@dataclass(frozen=True, slots=True)
class Moment:
    """Something that happened at episode time ``t_s`` [s]: a grasp (``clean_grasp`` on the
    first try), a ``fumble`` or a ``drop``; ``arm`` 0 left, 1 right (None for a drop)."""

    t_s: float
    kind: MomentKind
    arm: int | None = None

    @property
    def up(self) -> bool:
        """Whether it is good news (a grasp) rather than bad (a fumble, a drop)."""
        return self.kind in ("clean_grasp", "grasp")


def _tracks(
    t_s: ArrayLike, gripper: ArrayLike, object_pos: ArrayLike, target_pos: ArrayLike | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    t = np.asarray(t_s, dtype=np.float64)
    grip = np.asarray(gripper, dtype=np.float64)
    obj = np.asarray(object_pos, dtype=np.float64)
    n = t.shape[0] if t.ndim == 1 else -1
    if n < 0 or grip.shape != (n, 2) or obj.ndim != 3 or obj.shape[::2] != (n, 3):
        raise ValueError(
            "expected t_s (T,), gripper (T, 2) and object_pos (T, m, 3); got "
            f"{t.shape}, {grip.shape} and {obj.shape}"
        )
    target = None
    if target_pos is not None:
        target = np.asarray(target_pos, dtype=np.float64)
        if target.shape != (n, 2, 3):
            raise ValueError(f"expected target_pos ({n}, 2, 3); got {target.shape}")
    return t, grip, obj, target


def _closes(opening: np.ndarray) -> list[tuple[int, int | None]]:
    """(first closed frame, first reopened frame or None) of each close of one jaw."""
    out: list[tuple[int, int | None]] = []
    start: int | None = None
    for k, value in enumerate(opening):
        if start is None and value < CLOSED_BELOW:
            start = k
        elif start is not None and value > OPEN_ABOVE:
            out.append((start, k))
            start = None
    if start is not None:
        out.append((start, None))
    return out


def _moved(obj: np.ndarray, target: np.ndarray | None, arm: int, start: int, end: int) -> bool:
    """Whether an object within reach of the arm moved MOVE_M during frames [start, end)."""
    window = obj[start : max(end, start + 1)]
    moved = np.linalg.norm(window - window[0], axis=2).max(axis=0)  # (m,)
    if target is not None:
        near = np.linalg.norm(obj[start] - target[start, arm], axis=1) <= REACH_M
        moved = np.where(near, moved, 0.0)
    return bool(moved.max(initial=0.0) >= MOVE_M)


def _drops(t: np.ndarray, grip: np.ndarray, obj: np.ndarray) -> list[Moment]:
    if t.shape[0] < 2:
        return []
    dt = np.diff(t)
    vz = np.diff(obj[:, :, 2], axis=0) / np.where(dt > 0, dt, np.inf)[:, None]  # (T-1, m)
    falling = np.flatnonzero((vz < -DROP_SPEED_M_S).any(axis=1))
    drops: list[Moment] = []
    for k in falling:
        t_fall = float(t[k])
        if drops and t_fall - drops[-1].t_s < DROP_MERGE_S:
            continue
        window = (t >= t_fall - RELEASE_WINDOW_S) & (t <= t_fall)
        opened = grip[window] - grip[window][0]
        if opened.max(initial=0.0) >= RELEASE_OPENING:
            continue  # a jaw opened just before: a release, not a drop
        drops.append(Moment(t_fall, "drop"))
    return drops


def track_moments(
    t_s: ArrayLike,
    gripper: ArrayLike,
    object_pos: ArrayLike,
    target_pos: ArrayLike | None = None,
) -> list[Moment]:
    """Every grasp, fumble and drop of an episode, in time order (see the module docstring).

    Args:
        t_s: (T,) frame times in [s].
        gripper: (T, 2) jaw openings in [0, 1] (0 closed).
        object_pos: (T, m, 3) object positions in [m].
        target_pos: (T, 2, 3) commanded targets in [m], or None to count any object's motion.

    Raises:
        ValueError: for arrays of mismatched shapes.
    """
    t, grip, obj, target = _tracks(t_s, gripper, object_pos, target_pos)
    moments: list[Moment] = []
    for arm in range(2):
        fumbled = False
        for start, end in _closes(grip[:, arm]):
            if _moved(obj, target, arm, start, t.shape[0] if end is None else end):
                moments.append(Moment(float(t[start]), "grasp" if fumbled else "clean_grasp", arm))
                fumbled = False
            elif end is not None:
                moments.append(Moment(float(t[start]), "fumble", arm))
                fumbled = True
    moments += _drops(t, grip, obj)
    return sorted(moments, key=lambda m: m.t_s)


def thumbs_moments(
    t_s: ArrayLike,
    gripper: ArrayLike,
    object_pos: ArrayLike,
    target_pos: ArrayLike | None = None,
) -> list[Moment]:
    """The moments a careful labeler gives a thumb: clean grasps (up), fumbles and drops
    (down), in time order. Arguments as `track_moments`."""
    return [m for m in track_moments(t_s, gripper, object_pos, target_pos) if m.kind != "grasp"]


@dataclass(frozen=True, slots=True)
class QualityFactors:
    """What the quality of an episode is computed from; units in the names.

    ``subtask_count`` 0 means the task's subtasks are unknown (no partial credit);
    ``typical_path_m`` None skips the path term.
    """

    success: bool
    subtasks_done: int
    subtask_count: int
    duration_s: float
    nominal_s: float
    fumbles: int = 0
    drops: int = 0
    idle_fraction: float = 0.0
    path_length_m: float = 0.0
    typical_path_m: float | None = None


def _excess(ratio: float) -> float:
    """How far a ratio is above 1 (inf for a ratio that overflowed; 0 for NaN)."""
    return max(0.0, ratio - 1.0)


def quality_from_factors(f: QualityFactors) -> float:
    """The quality in [0, 10] (formula in the module docstring)."""
    if f.success:
        completion = 1.0
    elif f.subtask_count > 0:
        done = min(max(f.subtasks_done, 0), f.subtask_count)
        completion = FAILURE_CREDIT * done / f.subtask_count
    else:
        completion = 0.0
    penalty = W_FUMBLE * min(max(f.fumbles, 0), MAX_FUMBLES)
    penalty += W_DROP * min(max(f.drops, 0), MAX_DROPS)
    penalty += W_IDLE * float(np.clip(f.idle_fraction, 0.0, 1.0))
    if f.nominal_s > 0:
        penalty += W_TIME * min(1.0, _excess(max(f.duration_s, 0.0) / f.nominal_s) / 2.0)
    if f.typical_path_m is not None and f.typical_path_m > 0:
        penalty += W_PATH * min(1.0, _excess(max(f.path_length_m, 0.0) / f.typical_path_m))
    return MAX_QUALITY * completion * max(0.0, 1.0 - penalty)


def _number(summary: Mapping[str, Any], key: str) -> float:
    value = summary.get(key)
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return 0.0
    return number if np.isfinite(number) else 0.0


def episode_quality(
    summary: Mapping[str, Any],
    duration_s: float,
    nominal_s: float,
    success: bool,
    *,
    subtask_count: int = 0,
    fumbles: int = 0,
    drops: int = 0,
    typical_path_m: float | None = None,
) -> float:
    """An episode's ground-truth quality in [0, 10].

    Args:
        summary: the registry's episode summary: ``subtasks_detected`` (list),
            ``idle_fraction`` and ``path_length_m`` are read; missing ones count as 0.
        duration_s: the episode's length in [s].
        nominal_s: the task's nominal duration in [s].
        success: whether the simulator detected success (``summary["success_detected"]``).
        subtask_count: the task's number of subtasks.
        fumbles, drops: counted by `track_moments`.
        typical_path_m: the task's typical path (``TYPICAL_PATH_M``), or None.
    """
    detected = summary.get("subtasks_detected")
    done = (
        len({str(d.get("name")) for d in detected if isinstance(d, Mapping)})
        if isinstance(detected, list)
        else 0
    )
    return quality_from_factors(
        QualityFactors(
            success=success,
            subtasks_done=done,
            subtask_count=subtask_count,
            duration_s=duration_s,
            nominal_s=nominal_s,
            fumbles=fumbles,
            drops=drops,
            idle_fraction=_number(summary, "idle_fraction"),
            path_length_m=_number(summary, "path_length_m"),
            typical_path_m=typical_path_m,
        )
    )


def subtask_qualities(
    subtasks: Sequence[str],
    detected: Sequence[Mapping[str, Any]],
    moments: Sequence[Moment],
    nominal_s: float,
) -> list[float]:
    """Quality in [0, 10] of each subtask, in the task's order (module docstring).

    Args:
        subtasks: the task's subtask names.
        detected: the simulator's detections ``[{"name", "t_s"}]`` (the summary's
            ``subtasks_detected``), in any order.
        moments: the episode's moments (`track_moments`).
        nominal_s: the task's nominal duration in [s].
    """
    when: dict[str, float] = {}
    for item in detected:
        name, t = item.get("name"), item.get("t_s")
        if isinstance(name, str) and isinstance(t, int | float) and name not in when:
            when[name] = float(t)
    share_s = nominal_s / len(subtasks) if subtasks and nominal_s > 0 else 0.0
    ordered = sorted(when.values())
    qualities = []
    for name in subtasks:
        if name not in when:
            qualities.append(0.0)
            continue
        end = when[name]
        previous = max((t for t in ordered if t < end), default=None)
        start = 0.0 if previous is None else previous
        inside = [m for m in moments if (previous is None or previous < m.t_s) and m.t_s <= end]
        penalty = W_SUB_FUMBLE * sum(m.kind == "fumble" for m in inside)
        penalty += W_SUB_DROP * sum(m.kind == "drop" for m in inside)
        if share_s > 0:
            penalty += W_SUB_TIME * min(1.0, _excess((end - start) / share_s) / 2.0)
        qualities.append(MAX_QUALITY * max(0.0, 1.0 - penalty))
    return qualities


@dataclass(frozen=True, slots=True)
class EpisodeTruth:
    """Everything known about one episode's ground truth.

    Attributes:
        quality: the episode's quality in [0, 10] (`episode_quality`).
        subtasks: each subtask's quality in [0, 10], in the task's order.
        moments: every grasp, fumble and drop (`track_moments`), in time order.
        duration_s: the episode's length in [s].
    """

    quality: float
    subtasks: tuple[float, ...]
    moments: tuple[Moment, ...]
    duration_s: float

    @property
    def notable(self) -> list[Moment]:
        """The moments worth a thumb (see `thumbs_moments`)."""
        return [m for m in self.moments if m.kind != "grasp"]


def assess_episode(
    summary: Mapping[str, Any],
    duration_s: float,
    *,
    task: str,
    subtasks: Sequence[str],
    nominal_s: float,
    t_s: ArrayLike,
    gripper: ArrayLike,
    object_pos: ArrayLike,
    target_pos: ArrayLike | None = None,
    outcome: str | None = None,
) -> EpisodeTruth:
    """The ground truth of one episode from its summary and its recorded tracks.

    Args:
        summary: the registry's episode summary (``GET /api/episodes/{id}``).
        duration_s: the episode's length in [s].
        task: the task's name (picks ``TYPICAL_PATH_M``).
        subtasks: the task's subtask names.
        nominal_s: the task's nominal duration in [s].
        t_s, gripper, object_pos, target_pos: the replay's tracks (see `track_moments`).
        outcome: the episode's outcome, used only when the summary does not say whether
            the simulator detected success.
    """
    moments = track_moments(t_s, gripper, object_pos, target_pos)
    detected = summary.get("success_detected")
    success = bool(detected) if isinstance(detected, bool) else outcome == "success"
    quality = episode_quality(
        summary,
        duration_s,
        nominal_s,
        success,
        subtask_count=len(subtasks),
        fumbles=sum(m.kind == "fumble" for m in moments),
        drops=sum(m.kind == "drop" for m in moments),
        typical_path_m=TYPICAL_PATH_M.get(task),
    )
    found = summary.get("subtasks_detected")
    per_subtask = subtask_qualities(
        subtasks, found if isinstance(found, list) else [], moments, nominal_s
    )
    return EpisodeTruth(quality, tuple(per_subtask), tuple(moments), float(duration_s))
