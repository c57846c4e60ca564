"""Label fusion (DF1 §4.3): one terminal reward R in [0, 10] per episode from the scores of
the label kinds it has. Pure, no I/O.

API
---
- `KINDS` ``("mcq", "comparison", "quality")``: the kinds that score an episode (thumbs and
  markers shape the track, `backend.rewards.shaping`, but carry no score).
- `QUALITY_SCORES`: good 10, medium 5, bad 0.
- `kind_scores(mcq=…, comparison=…, quality=…)` → ``{kind: KindScore}``: each kind's score
  s_k in [0, 10] averaged over labelers, for the kinds with labels.
- `fuse(scores, weights)` → `Fusion`: ``R = Σ w_k s_k / Σ w_k`` over the kinds present
  with a weight > 0, and the per-kind breakdown; ``R`` None when no weighted kind is
  present.
- `check_weights(weights)`: the weights as floats, or a `FusionError` naming the problem.

Why ``Σ w_k s_k / Σ w_k``: DF1 writes ``(1/n) Σ w_k s_k`` over the n kinds present, which
with unit weights is the same number; dividing by the weights instead keeps R in [0, 10]
for any weights, and a kind with weight 0 is simply off.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

__all__ = [
    "DEFAULT_WEIGHTS",
    "KINDS",
    "QUALITY_SCORES",
    "Fusion",
    "FusionError",
    "KindScore",
    "check_weights",
    "fuse",
    "kind_scores",
]

MAX_SCORE = 10.0
KINDS = ("mcq", "comparison", "quality")
QUALITY_SCORES = {"good": 10.0, "medium": 5.0, "bad": 0.0}
DEFAULT_WEIGHTS = {kind: 1.0 for kind in KINDS}


class FusionError(ValueError):
    """Bad input to fusion; the message says what was expected."""


@dataclass(frozen=True, slots=True)
class KindScore:
    """One kind's score of an episode: ``score`` in [0, 10] from ``labels`` labels (for
    comparisons: the comparisons the rating is based on)."""

    score: float
    labels: int


@dataclass(frozen=True, slots=True)
class Fusion:
    """The terminal reward and what it is made of.

    Attributes:
        reward: R in [0, 10], or None when no kind with a weight > 0 is present.
        scores: the kinds present (weighted or not) and their scores.
        weights: the weight of every kind in `KINDS`, as used.
    """

    reward: float | None
    scores: dict[str, KindScore]
    weights: dict[str, float]


def _score(value: float, what: str) -> float:
    number = float(value)
    if not (math.isfinite(number) and 0.0 <= number <= MAX_SCORE):
        raise FusionError(f"{what} must be a score in [0, 10], got {value}")
    return number


def kind_scores(
    *,
    mcq: Sequence[float] = (),
    comparison: float | None = None,
    comparisons: int = 0,
    quality: Sequence[str] = (),
) -> dict[str, KindScore]:
    """Each kind's score of one episode, for the kinds it has labels of.

    Args:
        mcq: each labeler's rubric score in [0, 10] (``labeling.scoring.mcq_score`` of
            their current MCQ label); averaged.
        comparison: the episode's rescaled rating in [0, 10] (``ratings.rescale``), or None
            when it has not been compared.
        comparisons: how many comparisons that rating is based on (reported only).
        quality: each labeler's "good", "medium" or "bad"; scored 10, 5, 0 and averaged.

    Raises:
        FusionError: a score outside [0, 10], or an unknown quality.
    """
    out: dict[str, KindScore] = {}
    if mcq:
        values = [_score(v, "an MCQ score") for v in mcq]
        out["mcq"] = KindScore(sum(values) / len(values), len(values))
    if comparison is not None:
        out["comparison"] = KindScore(_score(comparison, "the comparison score"), comparisons)
    if quality:
        unknown = sorted({q for q in quality if q not in QUALITY_SCORES})
        if unknown:
            raise FusionError(
                f"quality must be one of {', '.join(QUALITY_SCORES)}; got {', '.join(unknown)}"
            )
        total = sum(QUALITY_SCORES[q] for q in quality)
        out["quality"] = KindScore(total / len(quality), len(quality))
    return out


def check_weights(weights: Mapping[str, float]) -> dict[str, float]:
    """The weight of every kind in `KINDS` (a kind left out weighs 0).

    Raises:
        FusionError: an unknown kind, a weight that is negative or not finite, or all zero.
    """
    unknown = sorted(set(weights) - set(KINDS))
    if unknown:
        raise FusionError(f"weights are for {', '.join(KINDS)}; unknown: {', '.join(unknown)}")
    out = {}
    for kind in KINDS:
        w = float(weights.get(kind, 0.0))
        if not (math.isfinite(w) and w >= 0.0):
            raise FusionError(f"the weight of {kind} must be a finite number ≥ 0, got {w}")
        out[kind] = w
    if not any(out.values()):
        raise FusionError("at least one weight must be > 0")
    return out


def fuse(scores: Mapping[str, KindScore], weights: Mapping[str, float]) -> Fusion:
    """``R = Σ w_k s_k / Σ w_k`` over the kinds in ``scores`` whose weight is > 0.

    Args:
        scores: the episode's kind scores (`kind_scores`).
        weights: a weight ≥ 0 per kind (`check_weights`).

    Raises:
        FusionError: bad weights, or a score of an unknown kind.
    """
    checked = check_weights(weights)
    unknown = sorted(set(scores) - set(KINDS))
    if unknown:
        raise FusionError(f"scores are for {', '.join(KINDS)}; unknown: {', '.join(unknown)}")
    total = sum(checked[k] for k in scores)
    if total <= 0.0:
        return Fusion(None, dict(scores), checked)
    weighted = sum(checked[k] * _score(s.score, f"the {k} score") for k, s in scores.items())
    # min() keeps float rounding from reporting 10.000000000000002.
    return Fusion(min(MAX_SCORE, weighted / total), dict(scores), checked)
