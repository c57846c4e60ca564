"""Per-frame loss weights for the training objectives: pure numpy, no I/O.

- ``bc``: every frame weighs 1.
- ``awbc`` (advantage-weighted BC, DF1 §4.3 "amplifying the influence of high-quality
  frames"): the advantage of frame t is its reward-to-go G_t = Σ_{s >= t} r_s (undiscounted,
  within its episode) minus a per-task baseline b(task, progress): the mean G of the task's
  frames in the same tenth of their episode (`BASELINE_BINS` bins of t / T). Comparing with
  frames at the same stage removes the fact that G shrinks along every episode, so a frame
  scores by how much better its episode goes on from there than the task's average. A is
  divided by its standard deviation over all frames, and w = clip(exp(β·A), 0, w_max).
- ``filter``: 1 for the frames of episodes with R >= a threshold (given, or a quantile of
  the episodes' R), 0 for the others.

Whatever the objective, its weights are multiplied by who drove the frame
(`correction_weights`, DAgger-style retraining): a supervisor's correction (an
intervention frame) by ``intervention_weight``, a frame a policy drove by itself (in a
policy or supervised episode) by ``autonomous_weight`` (0, HG-DAgger: learn only from the
human parts), a demonstration's frame by 1.

Rows follow the dataset: `episode_starts` (E + 1,) gives each episode's first row, then N.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]
BASELINE_BINS = 10


class ObjectiveError(ValueError):
    """The dataset lacks what the objective needs (rewards or returns), or keeps no frame."""


def _episode_of_rows(episode_starts: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    starts = np.asarray(episode_starts, dtype=np.int64)
    lengths = np.diff(starts)
    return np.repeat(np.arange(lengths.size), lengths), lengths


def bc_weights(n_frames: int) -> F64:
    """(N,) ones."""
    return np.ones(n_frames)


def reward_to_go(reward: ArrayLike, episode_starts: ArrayLike) -> F64:
    """(N,) G_t = Σ_{s >= t} r_s within each episode (undiscounted)."""
    r = np.asarray(reward, dtype=np.float64).reshape(-1)
    starts = np.asarray(episode_starts, dtype=np.int64)
    out = np.empty_like(r)
    for lo, hi in itertools.pairwise(starts):
        out[lo:hi] = np.cumsum(r[lo:hi][::-1])[::-1]
    return out


def progress_bins(episode_starts: ArrayLike, bins: int = BASELINE_BINS) -> NDArray[np.int64]:
    """(N,) bin of each frame's position t / T in its episode, 0 .. bins - 1."""
    episode, lengths = _episode_of_rows(episode_starts)
    starts = np.asarray(episode_starts, dtype=np.int64)
    position = np.arange(episode.size) - starts[:-1][episode]
    return np.minimum(position * bins // lengths[episode], bins - 1)


def advantages(
    reward: ArrayLike,
    episode_starts: ArrayLike,
    task_index: ArrayLike,
    bins: int = BASELINE_BINS,
) -> F64:
    """(N,) A_t = G_t - mean G over the frames of the same task and progress bin."""
    g = reward_to_go(reward, episode_starts)
    task = np.asarray(task_index, dtype=np.int64).reshape(-1)
    group = task * bins + progress_bins(episode_starts, bins)
    _, inverse = np.unique(group, return_inverse=True)
    sums = np.bincount(inverse, weights=g)
    counts = np.bincount(inverse)
    advantage: F64 = g - (sums / counts)[inverse]
    return advantage


def awbc_weights(
    reward: ArrayLike,
    episode_starts: ArrayLike,
    task_index: ArrayLike,
    beta: float,
    max_weight: float,
    bins: int = BASELINE_BINS,
) -> F64:
    """(N,) w = clip(exp(β · A / std(A)), 0, max_weight); all 1 when A does not vary.

    Frames of episodes without a reward track (NaN rewards) get A = 0, so w = 1. Raises
    ObjectiveError when no episode has a track.
    """
    r = np.asarray(reward, dtype=np.float64).reshape(-1)
    episode, _ = _episode_of_rows(episode_starts)
    starts = np.asarray(episode_starts, dtype=np.int64)
    tracked = np.ones(starts.size - 1, dtype=bool)
    np.logical_and.at(tracked, episode, np.isfinite(r))
    if not tracked.any():
        raise ObjectiveError("objective 'awbc': no episode of the dataset has a reward track")
    a = np.zeros_like(r)
    # Episodes without a track (NaN rewards) keep weight 1 and stay out of the baseline.
    kept = tracked[episode]
    sub_starts = np.concatenate([[0], np.cumsum(np.diff(starts)[tracked])])
    a[kept] = advantages(r[kept], sub_starts, np.asarray(task_index).reshape(-1)[kept], bins)
    std = float(a[kept].std())
    if std < 1e-12:
        return np.ones_like(a)
    weights: F64 = np.clip(np.exp(np.minimum(beta * a / std, 50.0)), 0.0, max_weight)
    return weights


def return_threshold(
    returns: ArrayLike, *, min_return: float | None, quantile: float | None
) -> float:
    """The R an episode needs to be kept: `min_return`, or the `quantile` of `returns`."""
    if min_return is not None:
        return float(min_return)
    if quantile is None:
        raise ObjectiveError("objective 'filter' needs filter_min_return or filter_quantile")
    return float(np.nanquantile(np.asarray(returns, dtype=np.float64), quantile))


def filter_weights(
    returns: ArrayLike,
    episode_starts: ArrayLike,
    *,
    min_return: float | None = None,
    quantile: float | None = None,
) -> F64:
    """(N,) 1 for frames of episodes with R >= the threshold, else 0.

    returns: (E,) episode returns. Raises ObjectiveError when no episode is kept.
    """
    r = np.asarray(returns, dtype=np.float64).reshape(-1)
    threshold = return_threshold(r, min_return=min_return, quantile=quantile)
    keep = r >= threshold
    if not keep.any():
        raise ObjectiveError(
            f"objective 'filter': no episode has R >= {threshold:g} (best R is {r.max():g})"
        )
    episode, _ = _episode_of_rows(episode_starts)
    weights: F64 = keep[episode].astype(np.float64)
    return weights


def correction_weights(
    episode_modes: Sequence[str],
    episode_starts: ArrayLike,
    intervention: ArrayLike | None,
    *,
    intervention_weight: float,
    autonomous_weight: float,
) -> F64:
    """(N,) multipliers of the objective's weights by who drove each frame.

    episode_modes: (E,) each episode's mode (teleop, policy, supervised); intervention:
    (N,) True on the frames a supervisor drove (None: none). An intervention frame gets
    ``intervention_weight``; any other frame of a policy or supervised episode (the policy
    drove it) ``autonomous_weight``; a teleop episode's frames 1.
    """
    episode, _ = _episode_of_rows(episode_starts)
    if len(episode_modes) != np.asarray(episode_starts).size - 1:
        raise ValueError(
            f"{len(episode_modes)} episode modes for {np.asarray(episode_starts).size - 1} episodes"
        )
    demonstration = np.array([m == "teleop" for m in episode_modes], dtype=bool)
    weights: F64 = np.where(demonstration[episode], 1.0, float(autonomous_weight))
    if intervention is not None:
        flags = np.asarray(intervention, dtype=bool).reshape(-1)
        if flags.size != weights.size:
            raise ValueError(f"{flags.size} intervention flags for {weights.size} frames")
        weights[flags] = float(intervention_weight)
    return weights


def correction_weight_share(weights: ArrayLike, intervention: ArrayLike | None) -> float:
    """The share of the total weight (N,) that falls on intervention frames, in [0, 1]
    (0 when there are none or the weights sum to 0)."""
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    total = float(w.sum())
    if intervention is None or total <= 0:
        return 0.0
    flags = np.asarray(intervention, dtype=bool).reshape(-1)
    return float(w[flags].sum()) / total
