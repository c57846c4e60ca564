"""From one episode's current labels to its terminal reward R, the breakdown of R, and the
inputs of its per-frame track. Pure: plain data in, numbers out, no I/O.

The reward job reads the labels (``backend.rewards.repository``), calls `assess` per
episode and `episode_track` per episode with frames; the rules it applies:

- **R** (``backend.rewards.fusion``): MCQ is the mean of the labelers' rubric scores,
  quality good 10 / medium 5 / bad 0 averaged, comparison the episode's rating rescaled to
  [0, 10] (``ratings.rescale``), present once the episode has a current comparison;
  ``R = Σ w_k s_k / Σ w_k`` over the kinds present with the task's current weights. An
  episode with only thumbs or markers has no R.
- **Segments**: the markers are the labelers' corrected sets when any labeler gave one,
  else the tutor's presses, else the simulator's detections (``shaping.choose_markers``);
  each segment's share of R follows its subtask's MCQ score, the rubric's questions about
  that subtask averaged over labelers (each label scored with its own rubric version).
- **Thumbs**: every labeler's events, each weighing 1 / (labelers who gave a thumbs label on
  the episode, empty sets included), so the labelers' thumbs are averaged, not summed.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.rewards import fusion, shaping
from backend.rewards.ratings import Rating, rescale

__all__ = [
    "Assessment",
    "EpisodeInputs",
    "assess",
    "chosen_markers",
    "episode_track",
    "snapshot_hash",
]


@dataclass
class EpisodeInputs:
    """One episode's current labels and what else its reward depends on.

    Attributes:
        mcq: (label id, rubric id, answers, score in [0, 10]) per labeler.
        quality: (label id, "good" | "medium" | "bad") per labeler.
        thumbs: (label id, events ``[{"t_s", "up", "note"}]``) per labeler.
        markers: (label id, corrected set ``[{"index", "name", "t_s"}]``) per labeler.
        comparison_ids: the current comparisons it takes part in.
        tutor_markers, detected_markers: the recorded markers ``{subtask index: t_s}``.
        revision: its ``episode_reward`` revision when read (0: no row yet).
    """

    episode_id: str
    file_path: str | None = None
    trim_start_s: float | None = None
    trim_end_s: float | None = None
    tutor_id: int | None = None
    mcq: list[tuple[int, int, dict[str, bool], float]] = field(default_factory=list)
    quality: list[tuple[int, str]] = field(default_factory=list)
    thumbs: list[tuple[int, list[dict[str, Any]]]] = field(default_factory=list)
    markers: list[tuple[int, list[dict[str, Any]]]] = field(default_factory=list)
    comparison_ids: list[int] = field(default_factory=list)
    tutor_markers: dict[int, float] = field(default_factory=dict)
    detected_markers: dict[int, float] = field(default_factory=dict)
    revision: int = 0

    @property
    def labeled(self) -> bool:
        """Whether it has any current label."""
        return bool(self.mcq or self.quality or self.thumbs or self.markers or self.comparison_ids)

    def label_ids(self) -> dict[str, list[int]]:
        """Its current label ids per kind, sorted (the label snapshot)."""
        return {
            "mcq": sorted(i for i, *_ in self.mcq),
            "quality": sorted(i for i, _ in self.quality),
            "thumbs": sorted(i for i, _ in self.thumbs),
            "markers": sorted(i for i, _ in self.markers),
            "comparison": sorted(self.comparison_ids),
        }


@dataclass(frozen=True)
class Assessment:
    """What the labels say about one episode.

    Attributes:
        reward: R in [0, 10], or None without a kind that scores (or all weighted 0).
        breakdown: the per-kind scores (``{"score", "labels"}``), the weights, where the
            markers came from and the thumbs counted, as stored and served.
        cuts_s: (K − 1,) segment boundaries [s]; segment_scores: (K,) their scores (NaN
            unknown), for ``shaping.progress_track``.
        thumbs: the weighted thumbs events.
    """

    reward: float | None
    breakdown: dict[str, Any]
    cuts_s: NDArray[np.float64]
    segment_scores: NDArray[np.float64]
    thumbs: tuple[shaping.Thumb, ...]


def snapshot_hash(episode: EpisodeInputs, weights_version: int) -> str:
    """sha256 (hex) of the label ids and the weights version the reward is computed from."""
    body = json.dumps({"labels": episode.label_ids(), "weights_version": weights_version})
    return hashlib.sha256(body.encode()).hexdigest()


def _subtask_scores(
    episode: EpisodeInputs, rubrics: Mapping[int, Sequence[Mapping[str, Any]]], n: int
) -> list[float | None]:
    per_label = [
        shaping.mcq_subtask_scores(rubrics.get(rubric, ()), [answers], n)
        for _, rubric, answers, _ in episode.mcq
    ]
    out: list[float | None] = []
    for k in range(n):
        known = [scores[k] for scores in per_label if scores[k] is not None]
        out.append(sum(known) / len(known) if known else None)  # type: ignore[arg-type]
    return out


def _marker_sets(episode: EpisodeInputs, n: int) -> list[dict[int, float]]:
    return [
        {int(m["index"]): float(m["t_s"]) for m in marks if 0 <= int(m["index"]) < n}
        for _, marks in episode.markers
    ]


def chosen_markers(episode: EpisodeInputs, n: int) -> tuple[dict[int, float], str]:
    """The markers ``{subtask index: t_s}`` that segment the episode, of its ``n`` subtasks,
    and where they came from: "labelers", "tutor", "detected" or "none"
    (``shaping.choose_markers``)."""
    labelers = _marker_sets(episode, n)
    tutor = {k: t for k, t in episode.tutor_markers.items() if 0 <= k < n}
    detected = {k: t for k, t in episode.detected_markers.items() if 0 <= k < n}
    chosen = shaping.choose_markers(labelers, tutor, detected)
    source = "labelers" if labelers else "tutor" if tutor else "detected" if detected else "none"
    return chosen, source


def assess(
    episode: EpisodeInputs,
    *,
    subtasks: Sequence[str],
    rubrics: Mapping[int, Sequence[Mapping[str, Any]]],
    rating: Rating | None,
    comparisons: int,
    weights: Mapping[str, float],
) -> Assessment:
    """R, its breakdown and the shaping inputs of one episode (module docstring).

    Args:
        episode: its current labels.
        subtasks: the task's subtask names, in order.
        rubrics: the questions of every rubric version its MCQ labels answered, by id.
        rating: its rating (None or ``comparisons`` 0: not compared).
        comparisons: the current comparisons the rating rests on.
        weights: the task's current fusion weights.

    Raises:
        FusionError: weights that are not valid (``fusion.check_weights``).
    """
    n = len(subtasks)
    compared = rating is not None and comparisons > 0
    scores = fusion.kind_scores(
        mcq=[min(10.0, max(0.0, score)) for *_, score in episode.mcq],
        comparison=float(rescale(rating.mu)) if compared and rating is not None else None,
        comparisons=comparisons,
        quality=[q for _, q in episode.quality],
    )
    fused = fusion.fuse(scores, weights)
    chosen, source = chosen_markers(episode, n)
    cuts, segment_scores = shaping.segments_from_markers(
        chosen, _subtask_scores(episode, rubrics, n)
    )
    givers = len(episode.thumbs)
    thumbs = tuple(
        shaping.Thumb(float(e["t_s"]), bool(e["up"]), 1.0 / givers)
        for _, events in episode.thumbs
        for e in events
    )
    breakdown = {
        "scores": {k: {"score": s.score, "labels": s.labels} for k, s in fused.scores.items()},
        "weights": fused.weights,
        "markers": source,
        "thumbs": {
            "labelers": givers,
            "up": sum(t.up for t in thumbs),
            "down": sum(not t.up for t in thumbs),
        },
    }
    return Assessment(fused.reward, breakdown, cuts, segment_scores, thumbs)


def episode_track(
    assessment: Assessment, t_s: ArrayLike, *, width_s: float = shaping.DEFAULT_WIDTH_S
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(r_prog, r), each (T,), at the frame times ``t_s`` [s] (``shaping.progress_track``
    then ``shaping.reward_track`` with R_max 10).

    Raises:
        ShapingError: frame times not (T,) and increasing; an episode without R.
    """
    if assessment.reward is None or not math.isfinite(assessment.reward):
        raise shaping.ShapingError("an episode without R has no reward track")
    prog = shaping.progress_track(
        t_s,
        assessment.reward,
        assessment.cuts_s,
        assessment.segment_scores,
        assessment.thumbs,
        width_s,
    )
    return prog, shaping.reward_track(prog, assessment.reward)
