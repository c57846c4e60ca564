"""Leaderboard metrics of tutors and labelers, and the drift rule. Pure functions, no I/O.

Tutors, per task, over their teleoperated episodes (`EpisodeFacts`):

- ``mean_reward``: the mean terminal reward R in [0, 10] over the episodes that have one;
- ``success_rate``: the share of episodes that succeeded, where success is the simulator's
  detection when the episode has one and the tutor's outcome otherwise (`succeeded`);
  ``tutor_success_rate`` is the tutor's own verdict, over the episodes they ended as a
  success or a failure, for comparison;
- ``median_success_s``: the median length in [s] of the successful episodes;
- ``episodes_per_hour``: episodes per hour of teleop time (time holding a robot, resets and
  pauses between episodes included);
- ``fumbles_per_episode``: fumbled grasps per episode, over the episodes whose moments are
  known; ``thumbs_down_per_min``: labelers' thumbs-downs per minute of labeled episode, each
  episode's downs averaged over the labelers who gave it thumbs.

Labelers, over their current labels of every kind (``backend.labeling.agreement`` scores
each label in [0, 1]): ``gold_scores`` each label with gold against it, ``peer_scores``
each label that shares its item with other labelers by its mean agreement with theirs.

Drift compares a recent window with everything before it (`drift`): flagged when both
sides hold at least ``MIN_DRIFT_ITEMS`` items, the difference of the means is at least the
metric's threshold, and it is at least ``DRIFT_Z`` standard errors (Welch) from zero, so a
handful of episodes cannot raise it on noise alone. Rates without per-item samples (labels
per hour) use a relative threshold instead (`rate_drift`).
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from backend.labeling.agreement import item_agreement

__all__ = [
    "AGREEMENT_DRIFT",
    "DRIFT_Z",
    "MIN_DRIFT_ITEMS",
    "RATE_DRIFT",
    "REWARD_DRIFT",
    "SUCCESS_DRIFT",
    "TREND_BUCKETS",
    "Drift",
    "EpisodeFacts",
    "RatedLabel",
    "Scored",
    "TrendBucket",
    "drift",
    "episodes_per_hour",
    "fumbles_per_episode",
    "gold_scores",
    "mean",
    "mean_reward",
    "median",
    "median_success_s",
    "peer_scores",
    "rate_drift",
    "split_by_time",
    "succeeded",
    "success_rate",
    "thumbs_down_per_min",
    "trend",
    "tutor_success_rate",
]

# A side of the comparison with fewer items than this never raises a drift flag.
MIN_DRIFT_ITEMS = 5
# The difference must be this many standard errors from zero as well as above threshold.
DRIFT_Z = 2.0
REWARD_DRIFT = 1.0  # points of R on [0, 10]
SUCCESS_DRIFT = 0.15  # share of episodes
AGREEMENT_DRIFT = 0.10  # share of agreement
RATE_DRIFT = 0.30  # relative change of a rate (labels per hour)
TREND_BUCKETS = 8
# The outcomes a tutor's own verdict is counted over.
SUCCESS_FAILURE = ("success", "failure")

Direction = Literal["up", "down"]
T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class EpisodeFacts:
    """What the tutor leaderboard knows of one episode.

    Attributes:
        started_s: start time [Unix s].
        duration_s: length [s] (ended minus started).
        success_detected: the simulator's success check, None when the episode has none.
        outcome: the tutor's outcome (success, failure, …), or None.
        reward: the terminal reward R in [0, 10], None when not computed.
        fumbles: fumbled grasps, None when the episode's moments are unknown.
        thumbs_down: thumbs-downs, averaged over the labelers who gave the episode thumbs;
            None when nobody did.
    """

    started_s: float
    duration_s: float
    success_detected: bool | None = None
    outcome: str | None = None
    reward: float | None = None
    fumbles: int | None = None
    thumbs_down: float | None = None


def mean(values: Iterable[float]) -> float | None:
    """The arithmetic mean; None for no values."""
    found = list(values)
    return math.fsum(found) / len(found) if found else None


def median(values: Iterable[float]) -> float | None:
    """The median; None for no values."""
    found = list(values)
    return float(statistics.median(found)) if found else None


def succeeded(episode: EpisodeFacts) -> bool:
    """The simulator's success check when the episode has one, else the tutor's outcome."""
    if episode.success_detected is not None:
        return episode.success_detected
    return episode.outcome == "success"


def success_rate(episodes: Sequence[EpisodeFacts]) -> float | None:
    """The share of ``episodes`` that succeeded (`succeeded`); None for none."""
    return mean(float(succeeded(e)) for e in episodes)


def tutor_success_rate(episodes: Sequence[EpisodeFacts]) -> float | None:
    """The share the tutor ended as a success, over those they ended as success or failure."""
    return mean(float(e.outcome == "success") for e in episodes if e.outcome in SUCCESS_FAILURE)


def mean_reward(episodes: Sequence[EpisodeFacts]) -> float | None:
    """The mean R over the episodes that have one; None when none has."""
    return mean(e.reward for e in episodes if e.reward is not None)


def median_success_s(episodes: Sequence[EpisodeFacts]) -> float | None:
    """The median length [s] of the successful episodes; None when none succeeded."""
    return median(e.duration_s for e in episodes if succeeded(e))


def episodes_per_hour(episodes: int, teleop_s: float) -> float | None:
    """Episodes per hour of ``teleop_s`` seconds at a robot; None without teleop time."""
    return episodes * 3600.0 / teleop_s if teleop_s > 0 else None


def fumbles_per_episode(episodes: Sequence[EpisodeFacts]) -> float | None:
    """Fumbled grasps per episode over the episodes whose moments are known."""
    return mean(float(e.fumbles) for e in episodes if e.fumbles is not None)


def thumbs_down_per_min(episodes: Sequence[EpisodeFacts]) -> float | None:
    """Thumbs-downs per minute over the episodes that got thumbs: Σ downs / Σ minutes;
    None when no episode got thumbs or they last no time."""
    labeled = [e for e in episodes if e.thumbs_down is not None]
    minutes = math.fsum(e.duration_s for e in labeled) / 60.0
    if not labeled or minutes <= 0:
        return None
    return math.fsum(e.thumbs_down for e in labeled if e.thumbs_down is not None) / minutes


@dataclass(frozen=True, slots=True)
class Drift:
    """A metric over the recent window against everything before it.

    Attributes:
        recent, history: the metric over each side (None when that side is empty).
        recent_n, history_n: items on each side (episodes, labels, gaps).
        delta: recent minus history, None unless both are known.
        flagged: whether the difference counts as drift (module docstring).
        direction: "up" or "down" when flagged, else None.
    """

    recent: float | None
    history: float | None
    recent_n: int
    history_n: int
    delta: float | None
    flagged: bool
    direction: Direction | None


def _variance(values: Sequence[float]) -> float:
    return statistics.variance(values) if len(values) > 1 else 0.0


def drift(recent: Sequence[float], history: Sequence[float], threshold: float) -> Drift:
    """The drift of a mean between two samples (per-episode R, 0/1 successes, per-label
    agreement in [0, 1]).

    Flagged when both samples hold at least ``MIN_DRIFT_ITEMS`` values,
    ``|mean(recent) − mean(history)| ≥ threshold`` and that difference is at least
    ``DRIFT_Z`` times its Welch standard error ``√(s_r²/n_r + s_h²/n_h)`` (s² the sample
    variances).
    """
    now, before = mean(recent), mean(history)
    delta = None if now is None or before is None else now - before
    flagged = False
    if delta is not None and min(len(recent), len(history)) >= MIN_DRIFT_ITEMS:
        se = math.sqrt(_variance(recent) / len(recent) + _variance(history) / len(history))
        flagged = abs(delta) >= threshold and abs(delta) >= DRIFT_Z * se
    return Drift(now, before, len(recent), len(history), delta, flagged, _direction(delta, flagged))


def rate_drift(
    recent: float | None,
    history: float | None,
    recent_n: int,
    history_n: int,
    relative: float = RATE_DRIFT,
) -> Drift:
    """The drift of a rate (labels per hour) measured over ``recent_n`` and ``history_n``
    items: flagged when both are at least ``MIN_DRIFT_ITEMS`` and the rate changed by at
    least ``relative`` of its history."""
    delta = None if recent is None or history is None else recent - history
    flagged = (
        delta is not None
        and history is not None
        and history > 0
        and min(recent_n, history_n) >= MIN_DRIFT_ITEMS
        and abs(delta) >= relative * history
    )
    return Drift(recent, history, recent_n, history_n, delta, flagged, _direction(delta, flagged))


def _direction(delta: float | None, flagged: bool) -> Direction | None:
    if not flagged or delta is None:
        return None
    return "up" if delta > 0 else "down"


def split_by_time(
    items: Iterable[T], times_s: Iterable[float], since_s: float
) -> tuple[list[T], list[T]]:
    """``(recent, history)``: the items at or after ``since_s`` [Unix s], and those before."""
    recent: list[T] = []
    history: list[T] = []
    for item, t in zip(items, times_s, strict=True):
        (recent if t >= since_s else history).append(item)
    return recent, history


@dataclass(frozen=True, slots=True)
class TrendBucket:
    """One window of a trend: ``[start_s, start_s + window)`` [Unix s], its episodes, their
    success rate and mean R (None when the bucket has none)."""

    start_s: float
    episodes: int
    success_rate: float | None
    mean_reward: float | None


def trend(
    episodes: Sequence[EpisodeFacts],
    now_s: float,
    window_s: float,
    buckets: int = TREND_BUCKETS,
) -> list[TrendBucket]:
    """The episodes in ``buckets`` consecutive windows of ``window_s`` ending at ``now_s``,
    oldest first (the last one is the recent window of `drift`).

    Raises:
        ValueError: for a window that is not positive or no buckets.
    """
    if window_s <= 0 or buckets < 1:
        raise ValueError(f"expected window_s > 0 and buckets >= 1, got {window_s}, {buckets}")
    out = []
    for i in range(buckets, 0, -1):
        start, end = now_s - i * window_s, now_s - (i - 1) * window_s
        inside = [e for e in episodes if start <= e.started_s < end]
        out.append(TrendBucket(start, len(inside), success_rate(inside), mean_reward(inside)))
    return out


@dataclass(frozen=True, slots=True)
class RatedLabel:
    """One current label: its kind, item (an episode id, or a pair key for comparisons),
    labeler, payload (the shapes of ``backend.labeling.agreement``) and time [Unix s]."""

    kind: str
    item: str
    labeler: int
    payload: Mapping[str, Any]
    at_s: float


@dataclass(frozen=True, slots=True)
class Scored:
    """A label's agreement in [0, 1] and the label's time [Unix s]."""

    at_s: float
    score: float


def gold_scores(
    labels: Iterable[RatedLabel], gold: Mapping[tuple[str, str], Mapping[str, Any]]
) -> dict[int, list[Scored]]:
    """Per labeler, the agreement of each of their labels that has gold, from ``gold``
    keyed by (item, kind)."""
    out: dict[int, list[Scored]] = defaultdict(list)
    for label in labels:
        expected = gold.get((label.item, label.kind))
        if expected is None:
            continue
        score = item_agreement(label.kind, label.payload, expected)
        if score is not None:
            out[label.labeler].append(Scored(label.at_s, score))
    return dict(out)


def peer_scores(labels: Iterable[RatedLabel]) -> dict[int, list[Scored]]:
    """Per labeler, for each of their labels whose item other labelers labeled too (same
    kind), the mean agreement with those labels; labels with nothing to compare are left
    out."""
    by_item: dict[tuple[str, str], list[RatedLabel]] = defaultdict(list)
    for label in labels:
        by_item[(label.kind, label.item)].append(label)
    out: dict[int, list[Scored]] = defaultdict(list)
    for rated in by_item.values():
        for mine in rated:
            scores = [
                s
                for theirs in rated
                if theirs.labeler != mine.labeler
                and (s := item_agreement(mine.kind, mine.payload, theirs.payload)) is not None
            ]
            if scores:
                out[mine.labeler].append(Scored(mine.at_s, math.fsum(scores) / len(scores)))
    return dict(out)
