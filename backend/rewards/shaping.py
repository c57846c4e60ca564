"""Reward shaping (DF1 §4.4): the terminal reward R spread over an episode's frames as
progress, and the per-frame reward derived from it. Pure, numpy in and out.

API
---
- `progress_track(t_s, R, cuts_s, segment_scores, thumbs, width_s)` → r_prog (T,) with
  ``Σ r_prog = R``: piecewise-linear progress over subtask segments, each segment's share
  of R from its score, plus a Gaussian bump per thumb (up +, down −), renormalized.
- `reward_track(r_prog, R, R_max=10)` → r (T,): ``r_t = r_prog_t − R_max/T``, plus R on
  the last frame; so ``Σ r = 2R − R_max``.
- `uniform_progress(t_s, R)`: the fallback without markers or MCQ (R/T for even frames).
- Inputs from labels: `choose_markers` (labelers' corrections over the tutor's over the
  detected), `segments_from_markers` (marker times → cuts and segment scores),
  `mcq_subtask_scores` (each subtask's rubric score averaged over labelers), `Thumb`.

How the track is built
----------------------
Each frame k stands for the time from halfway to the previous frame to halfway to the next
(the first and last frame: half a period beyond their time), so frames sampled evenly get
equal time and the fallback is DF1's R/T. The progress is a cumulative curve P(t) over that
span, and frame k's progress is the increase of P across its time: ``Σ r_prog = R`` holds
for any sampling, and sampling the same episode at 25 Hz or 50 Hz (or at a dataset's
selected frames) gives the same cumulative progress at the same times, up to half a frame
of progress. The shape is made for a reward of 1 and multiplied by R.

1. *Segments*: the cut times split the span into segments; segment k gets the share
   ``score_k / Σ score`` of the progress, uniformly over its time (P piecewise linear).
   A segment whose score is unknown (NaN) takes the mean of the known ones; without any
   known positive score the shares follow the segments' durations (uniform progress).
2. *Thumbs*: each thumb adds a Gaussian of standard deviation ``width_s`` centred at its
   time, cut to the span and scaled to area ``bump_share × weight`` (up: +, down: −).
3. *Clipping*: a thumbs-down can take back only progress already made: where P would
   fall below 0 (a thumbs-down before anything was achieved) it is held at 0, and the
   downs together may remove at most ``max_down_share`` of the progress (more downs are
   each scaled down to share that). Progress therefore never goes below 0, and P stays
   non-decreasing without thumbs-downs.
4. *Renormalizing*: P is divided by its end value, so the track sums to R again (ups make
   the rest of the episode count less, downs more).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr

__all__ = [
    "DEFAULT_BUMP_SHARE",
    "DEFAULT_WIDTH_S",
    "MAX_DOWN_SHARE",
    "R_MAX",
    "ShapingError",
    "Thumb",
    "choose_markers",
    "frame_edges",
    "mcq_subtask_scores",
    "progress_track",
    "reward_track",
    "segments_from_markers",
    "uniform_progress",
]

R_MAX = 10.0
# DF1 gives no width; a person's thumb lands 0.1–0.5 s after the moment it is about.
DEFAULT_WIDTH_S = 0.5
# Each thumb moves this share of the episode's progress (times the thumb's weight).
DEFAULT_BUMP_SHARE = 0.05
MAX_DOWN_SHARE = 0.5
# The grid on which a clipped curve is followed, in widths; and its most points.
_GRID_PER_WIDTH = 20
_GRID_MAX_POINTS = 1_000_000


class ShapingError(ValueError):
    """Bad input to shaping; the message says what was expected."""


@dataclass(frozen=True, slots=True)
class Thumb:
    """A thumbs event at episode time ``t_s`` [s]: ``up`` (True) or down, with ``weight``
    ≥ 0 (e.g. 1 / the number of labelers who gave thumbs on the episode, so their thumbs
    are averaged)."""

    t_s: float
    up: bool
    weight: float = 1.0


def _times(t_s: ArrayLike) -> NDArray[np.float64]:
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ShapingError(f"expected frame times t_s of shape (T,) with T ≥ 1; got {t.shape}")
    if not np.isfinite(t).all():
        raise ShapingError("frame times must be finite numbers of seconds")
    if t.shape[0] > 1 and not (np.diff(t) > 0).all():
        raise ShapingError("frame times must be strictly increasing")
    return t


def _reward(R: float) -> float:
    value = float(R)
    if not (math.isfinite(value) and value >= 0.0):
        raise ShapingError(f"R must be a finite number ≥ 0, got {R}")
    return value


def frame_edges(t_s: ArrayLike) -> NDArray[np.float64]:
    """The (T + 1,) time edges of frames (T,) [s]: midpoints between frames, and half a
    period before the first and after the last (a single frame: ± 0.5 s).

    Raises:
        ShapingError: times that are not (T,), finite and strictly increasing.
    """
    t = _times(t_s)
    if t.shape[0] == 1:
        return np.array([t[0] - 0.5, t[0] + 0.5])
    mid = 0.5 * (t[1:] + t[:-1])
    return np.concatenate(([t[0] - 0.5 * (t[1] - t[0])], mid, [t[-1] + 0.5 * (t[-1] - t[-2])]))


def uniform_progress(t_s: ArrayLike, R: float) -> NDArray[np.float64]:
    """Progress spread evenly over time (DF1's fallback: R/T for evenly sampled frames),
    (T,), summing to R."""
    edges = frame_edges(t_s)
    return np.asarray(_reward(R) * np.diff(edges) / (edges[-1] - edges[0]))


def _segment_shares(
    bounds: NDArray[np.float64], scores: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Boundaries of the non-empty segments and their shares (summing to 1)."""
    known = scores[np.isfinite(scores)]
    filled = np.where(np.isfinite(scores), scores, known.mean() if known.size else 0.0)
    durations = np.diff(bounds)
    if not (filled.sum() > 0.0):
        filled = durations.copy()  # no known positive score: uniform in time
    # An empty segment (two cuts at one time, or a cut outside the span) hands its share
    # to the next non-empty one (the last to the previous).
    keep = durations > 0.0
    shares = np.zeros_like(filled)
    carry = 0.0
    for k in range(filled.shape[0]):
        carry += filled[k]
        if keep[k]:
            shares[k], carry = carry, 0.0
    if carry:
        shares[np.flatnonzero(keep)[-1]] += carry
    kept_bounds = np.concatenate(([bounds[0]], bounds[1:][keep]))
    kept = shares[keep]
    return kept_bounds, kept / kept.sum()


def _bump_cdfs(
    x: NDArray[np.float64],
    thumbs: Sequence[Thumb],
    start: float,
    end: float,
    width_s: float,
    bump_share: float,
    max_down_share: float,
) -> NDArray[np.float64]:
    """Σ signed area × the bump's cumulative share at times x, for the thumbs."""
    if not thumbs:
        return np.zeros_like(x)
    centres = np.array([min(max(float(th.t_s), start), end) for th in thumbs])
    areas = np.array([bump_share * float(th.weight) for th in thumbs])
    up = np.array([th.up for th in thumbs], dtype=bool)
    down_total = float(areas[~up].sum())
    if down_total > max_down_share:
        areas[~up] *= max_down_share / down_total
    low = ndtr((start - centres) / width_s)
    mass = ndtr((end - centres) / width_s) - low  # the part of each Gaussian inside the span
    cdf = (ndtr((x[:, None] - centres[None, :]) / width_s) - low) / mass
    signed = np.where(up, areas, -areas)
    return np.asarray(cdf @ signed)


def progress_track(
    t_s: ArrayLike,
    R: float,
    cuts_s: ArrayLike = (),
    segment_scores: ArrayLike = (1.0,),
    thumbs: Sequence[Thumb] = (),
    width_s: float = DEFAULT_WIDTH_S,
    *,
    bump_share: float = DEFAULT_BUMP_SHARE,
    max_down_share: float = MAX_DOWN_SHARE,
) -> NDArray[np.float64]:
    """Per-frame progress r_prog (T,) summing to R (module docstring for the construction).

    Args:
        t_s: (T,) frame times in [s], strictly increasing (any rate, even uneven).
        R: the terminal reward, ≥ 0 (usually in [0, 10]).
        cuts_s: (K − 1,) non-decreasing times [s] where one subtask segment ends and the
            next begins (`segments_from_markers`); none: one segment.
        segment_scores: (K,) each segment's score ≥ 0 (NaN: unknown), any scale.
        thumbs: the thumbs events; times outside the frames' span count at its ends.
        width_s: the standard deviation of a thumb's bump in [s] (> 0).
        bump_share: each thumb's area as a share of the progress, times its weight (≥ 0).
        max_down_share: the most the downs together take back, in [0, 1).

    Raises:
        ShapingError: a shape, order or value outside what is described here.
    """
    edges = frame_edges(t_s)
    reward = _reward(R)
    cuts = np.asarray(cuts_s, dtype=np.float64).reshape(-1)
    scores = np.asarray(segment_scores, dtype=np.float64).reshape(-1)
    if scores.shape[0] != cuts.shape[0] + 1:
        raise ShapingError(
            f"expected one segment score more than cuts; got {scores.shape[0]} scores and "
            f"{cuts.shape[0]} cuts"
        )
    if not np.isfinite(cuts).all() or (np.diff(cuts) < 0).any():
        raise ShapingError("cuts must be finite times in [s], in non-decreasing order")
    if (scores[np.isfinite(scores)] < 0).any() or np.isinf(scores).any():
        raise ShapingError("segment scores must be numbers ≥ 0 (NaN: unknown)")
    if not (math.isfinite(width_s) and width_s > 0):
        raise ShapingError(f"width_s must be a finite number of seconds > 0, got {width_s}")
    if not (math.isfinite(bump_share) and bump_share >= 0):
        raise ShapingError(f"bump_share must be a finite number ≥ 0, got {bump_share}")
    if not 0.0 <= max_down_share < 1.0:
        raise ShapingError(f"max_down_share must lie in [0, 1), got {max_down_share}")
    for th in thumbs:
        if not (math.isfinite(th.t_s) and math.isfinite(th.weight) and th.weight >= 0):
            raise ShapingError(f"a thumb needs a finite time and a weight ≥ 0, got {th}")
    start, end = float(edges[0]), float(edges[-1])
    bounds, shares = _segment_shares(
        np.concatenate(([start], np.clip(cuts, start, end), [end])), scores
    )
    cumulative_shares = np.concatenate(([0.0], np.cumsum(shares)))

    def raw(x: NDArray[np.float64]) -> NDArray[np.float64]:
        base = np.interp(x, bounds, cumulative_shares)
        bumps = _bump_cdfs(x, thumbs, start, end, width_s, bump_share, max_down_share)
        return np.asarray(base + bumps)

    if any(not th.up for th in thumbs):
        # Hold P at 0 where it would go below (a running minimum, followed on a grid that
        # depends on the span and the width only, so every frame rate sees the same curve).
        step = max(width_s / _GRID_PER_WIDTH, (end - start) / _GRID_MAX_POINTS)
        grid = np.union1d(np.arange(start, end, step), edges)
        values = raw(grid)
        held = values - np.minimum(np.minimum.accumulate(values), 0.0)
        at_edges = held[np.searchsorted(grid, edges)]
    else:
        at_edges = raw(edges)
    at_edges = at_edges - at_edges[0]
    return np.asarray(reward * np.diff(at_edges) / at_edges[-1])


def reward_track(r_prog: ArrayLike, R: float, R_max: float = R_MAX) -> NDArray[np.float64]:
    """The per-frame reward (T,): ``r_t = r_prog_t − R_max / T``, and ``+ R`` on the last
    frame (DF1 §4.4); since Σ r_prog = R, ``Σ r = 2R − R_max``.

    Raises:
        ShapingError: ``r_prog`` not (T,) finite with T ≥ 1, or R or R_max not finite.
    """
    prog = np.asarray(r_prog, dtype=np.float64)
    if prog.ndim != 1 or prog.shape[0] == 0 or not np.isfinite(prog).all():
        raise ShapingError(f"expected r_prog of shape (T,), T ≥ 1, finite; got {prog.shape}")
    if not (math.isfinite(R) and math.isfinite(R_max)):
        raise ShapingError(f"R and R_max must be finite, got {R} and {R_max}")
    r = prog - R_max / prog.shape[0]
    r[-1] += R
    return np.asarray(r)


def choose_markers(
    labelers: Sequence[Mapping[int, float]],
    tutor: Mapping[int, float],
    detected: Mapping[int, float],
) -> dict[int, float]:
    """The subtask markers ``{subtask index: t_s}`` that segment the episode.

    Labelers' corrected sets win over the tutor's, the tutor's over the simulator's
    detections. With several labelers, a subtask is marked when at least half of their
    sets mark it, at the median of their times.

    Args:
        labelers: each labeler's current markers label (possibly empty: "none happened").
        tutor: the tutor's presses while recording.
        detected: the simulator's detections.
    """
    if labelers:
        chosen: dict[int, float] = {}
        for index in sorted({k for marks in labelers for k in marks}):
            times = [float(marks[index]) for marks in labelers if index in marks]
            if 2 * len(times) >= len(labelers):
                chosen[index] = statistics.median(times)
        return chosen
    source = tutor if tutor else detected
    return {int(k): float(v) for k, v in source.items()}


def segments_from_markers(
    markers: Mapping[int, float], subtask_scores: Sequence[float | None]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cuts and segment scores for `progress_track` from the chosen markers.

    Markers are taken in time order: the segment ending at a subtask's marker carries that
    subtask's score. The time after the last marker is one more segment: it carries the
    mean score of the subtasks not marked (attempted, not completed), or 0 when all were
    (nothing is left to achieve). No markers: one segment (uniform progress).

    Args:
        markers: ``{subtask index: t_s}`` (`choose_markers`).
        subtask_scores: (n,) each subtask's score (`mcq_subtask_scores`), None unknown.

    Returns:
        (cuts (K − 1,), scores (K,)) with NaN for an unknown score.

    Raises:
        ShapingError: a marker index outside ``range(len(subtask_scores))``.
    """
    n = len(subtask_scores)
    bad = sorted(k for k in markers if not 0 <= k < n)
    if bad:
        raise ShapingError(f"marker subtask indexes must lie in [0, {n}); got {bad}")
    if not markers:
        return np.zeros(0), np.ones(1)

    def value(k: int) -> float:
        score = subtask_scores[k]
        return float("nan") if score is None else float(score)

    ordered = sorted(markers.items(), key=lambda item: (item[1], item[0]))
    cuts = np.array([t for _, t in ordered], dtype=np.float64)
    scores = [value(k) for k, _ in ordered]
    unmarked = [value(k) for k in range(n) if k not in markers]
    known = [s for s in unmarked if math.isfinite(s)]
    if not unmarked:
        tail = 0.0
    elif known:
        tail = sum(known) / len(known)
    else:
        tail = float("nan")
    return cuts, np.array([*scores, tail], dtype=np.float64)


def mcq_subtask_scores(
    questions: Sequence[Mapping[str, Any]],
    answers: Sequence[Mapping[str, bool]],
    subtask_count: int,
) -> list[float | None]:
    """Each subtask's rubric score in [0, 10]: ``10 × Σ weight(yes) / Σ weight`` over the
    questions about it (``"subtask": k``), averaged over the labelers' answers; None for a
    subtask without questions or without answers.

    Args:
        questions: the rubric's ``{"key", "weight", "subtask"}`` (subtask None: overall).
        answers: each labeler's ``{key: bool}``; a key missing counts as no.
        subtask_count: the task's number of subtasks.
    """
    out: list[float | None] = []
    for k in range(subtask_count):
        about = [q for q in questions if q.get("subtask") == k]
        total = sum(float(q["weight"]) for q in about)
        if not about or not answers or total <= 0:
            out.append(None)
            continue
        per_labeler = [
            10.0 * sum(float(q["weight"]) for q in about if a.get(str(q["key"])) is True) / total
            for a in answers
        ]
        out.append(min(10.0, sum(per_labeler) / len(per_labeler)))
    return out
