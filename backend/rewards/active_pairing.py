"""Which two episodes a labeler compares next, chosen for what the answer will tell. Pure.

API
---
- `next_pair_active(candidates, ratings, comparisons, rng, *, target, coverage=1)` →
  ``(left, right)`` or None: a drop-in for ``backend.labeling.pairing.next_pair`` that also
  reads the current ratings (`backend.rewards.ratings.Rating` per episode, in logits).
- `pair_information(mu, sigma)` → (n, n): the expected information of comparing each pair.

The criterion
-------------
For ratings a, b with posterior spread ``s² = σ_a² + σ_b²``, the information a comparison
gives about the strengths (the mutual information between the outcome and the strength
difference) is, to second order in ``s``, ``½ · p(1 − p) · s²``, where ``p`` is the
chance that a is preferred (`ratings.win_probability`). It is large for a pair whose
outcome is uncertain (``p`` near ½: close in the current ranking) *and* whose ratings are
uncertain, so sure pairs and well-known episodes are left alone: the match quality of
TrueSkill-like systems weighted by uncertainty, the greedy step of ASAP (active sampling
for pairwise comparisons) without its full message passing. Computed for all pairs at
once: 500 candidates take a few milliseconds (``dfactory bench ranking`` measures it).

Coverage, the target and repeats
--------------------------------
As in ``next_pair``, one of the two is below ``target`` comparisons (at target, an episode
may still be the partner), and a pair this labeler has judged, in either order, is never
offered again. Before information counts, every episode gets ``coverage`` comparisons: while
some candidate below ``min(coverage, target)`` can still be paired, the first episode is
drawn among the least compared of those, and only its partner is chosen for information.
Ties in the criterion are broken at random, and which one is shown left is random, so a
position bias of the labeler cancels out.
"""

from __future__ import annotations

import math
import random
from collections.abc import Collection, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.labeling.pairing import PairCandidate
from backend.rewards.ratings import PRIOR, Rating

__all__ = ["next_pair_active", "pair_information"]

# Scores within this relative distance of the best count as tied (float noise).
_TIE_TOLERANCE = 1e-9


def pair_information(mu: ArrayLike, sigma: ArrayLike) -> NDArray[np.float64]:
    """Expected information of comparing episodes i and j, for all pairs: (n, n), symmetric,
    ``½ · p_ij (1 − p_ij) · (σ_i² + σ_j²)`` (module docstring), 0 on the diagonal.

    Args:
        mu: (n,) strengths in logits.
        sigma: (n,) their standard errors in logits (> 0).

    Raises:
        ValueError: arrays of other shapes, or values that are not finite.
    """
    m = np.asarray(mu, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    if m.ndim != 1 or s.shape != m.shape:
        raise ValueError(f"expected mu (n,) and sigma (n,); got {m.shape} and {s.shape}")
    if not (np.isfinite(m).all() and np.isfinite(s).all()):
        raise ValueError("mu and sigma must be finite numbers of logits")
    spread2 = s[:, None] ** 2 + s[None, :] ** 2
    diff = (m[:, None] - m[None, :]) / np.sqrt(1.0 + math.pi / 8.0 * spread2)
    p = 0.5 * (1.0 + np.tanh(diff / 2.0))  # σ(diff), no overflow
    info = 0.5 * p * (1.0 - p) * spread2
    np.fill_diagonal(info, 0.0)
    return np.asarray(info)


def _pick(scores: NDArray[np.float64], rng: random.Random) -> int:
    """The flat index of a best entry (> -inf), at random among equals; -1 when none."""
    best = float(scores.max(initial=-np.inf))
    if best == -np.inf:
        return -1
    ties = np.flatnonzero(scores >= best - abs(best) * _TIE_TOLERANCE)
    return int(ties[rng.randrange(ties.size)])


def next_pair_active(
    candidates: Sequence[PairCandidate],
    ratings: Mapping[str, Rating],
    comparisons: Collection[frozenset[str]],
    rng: random.Random,
    *,
    target: int,
    coverage: int = 1,
) -> tuple[str, str] | None:
    """The next (left, right) pair for one labeler, or None when there is none.

    Args:
        candidates: the episodes of one task the labeler may see (their own teleop
            episodes already left out), with everyone's comparison counts.
        ratings: the current rating of each episode; one missing is at `PRIOR`.
        comparisons: the unordered pairs this labeler has already judged.
        rng: the randomness for tie-breaks and sides.
        target: comparisons per episode the queue asks for; one of the two is below it.
        coverage: comparisons every episode gets before information decides (≥ 0).

    Raises:
        ValueError: ``coverage`` below 0.
    """
    if coverage < 0:
        raise ValueError(f"coverage must be ≥ 0, got {coverage}")
    n = len(candidates)
    if n < 2:
        return None
    ids = [c.episode_id for c in candidates]
    index = {e: k for k, e in enumerate(ids)}
    counts = np.array([c.comparisons for c in candidates], dtype=np.int64)
    rated = [ratings.get(e, PRIOR) for e in ids]
    scores = pair_information([r.mu for r in rated], [r.sigma for r in rated])
    # Never the same episode twice, never a pair this labeler judged.
    np.fill_diagonal(scores, -np.inf)
    for pair in comparisons:
        if len(pair) == 2:
            a, b = tuple(pair)
            if a in index and b in index:
                scores[index[a], index[b]] = scores[index[b], index[a]] = -np.inf
    # Rows are the first episode: it must be below target.
    scores[counts >= target, :] = -np.inf
    pairable = np.isfinite(scores).any(axis=1)
    floor = min(coverage, target)
    uncovered = np.flatnonzero(pairable & (counts < floor))
    if uncovered.size:
        fewest = counts[uncovered].min()
        firsts = uncovered[counts[uncovered] == fewest]
        first = int(firsts[rng.randrange(firsts.size)])
        second = _pick(scores[first], rng)
    else:
        flat = _pick(scores, rng)
        if flat < 0:
            return None
        first, second = divmod(flat, n)
    if rng.random() < 0.5:
        return ids[first], ids[second]
    return ids[second], ids[first]
