"""How one bot labeler errs: a seeded noise model around the ground truth, and the pure
functions that turn the truth into that labeler's answers.

A bot sees an episode's quality q (``backend.labeling.ground_truth``) as
``q̃ = clip(q + bias + N(0, noise_sd), 0, 10)``, drawn afresh on every look, and answers:

- quality: good when q̃ ≥ ``GOOD_FROM``, bad below ``BAD_BELOW``, else medium;
- MCQ: each question yes with probability ``σ((q̃_k − 5) / MCQ_SCALE)``, q̃_k the perceived
  quality of the question's subtask (or of the whole episode for overall questions);
- comparison: "can't tell" when ``|q̃_a − q̃_b| < tie_margin``, else left with probability
  ``σ((q̃_a − q̃_b) / temperature)`` (Bradley–Terry on the perceived qualities);
- thumbs: one per notable moment, missed with ``thumb_miss_rate``, late by a reaction
  time with ``thumb_jitter_s`` spread, plus false ones at ``thumb_false_per_min``;
- markers: the tutor's set, with a wrong, missing or extra marker (off the simulator's
  detection by more than ``MARKER_TOLERANCE_S``) corrected with ``marker_notice_rate``.

With ``careless_rate`` a label is answered at random instead (markers: left as they are).
Everything is a function of the noise, a seeded generator and plain data: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.labeling.ground_truth import MAX_QUALITY, Moment

BIAS_RANGE = (-1.5, 1.5)
NOISE_SD_RANGE = (0.3, 2.0)
CARELESS_RATE_RANGE = (0.0, 0.12)
PACE_RANGE = (0.6, 1.8)
THUMB_MISS_RANGE = (0.05, 0.4)
THUMB_FALSE_RANGE_PER_MIN = (0.0, 1.5)
THUMB_JITTER_RANGE_S = (0.1, 0.5)
MARKER_NOTICE_RANGE = (0.5, 1.0)
MARKER_JITTER_RANGE_S = (0.05, 0.3)
TEMPERATURE_RANGE = (0.5, 2.0)
TIE_MARGIN_RANGE = (0.0, 0.5)

GOOD_FROM = 7.5
BAD_BELOW = 4.0
MCQ_SCALE = 1.0
MARKER_TOLERANCE_S = 0.5
# A person presses a thumb this long after seeing the moment, on average [s].
THUMB_REACTION_S = 0.25
# Time on an item: pace × (share of the episode watched × its length + thinking), per kind.
WATCH_SHARE = {"mcq": 1.0, "quality": 0.6, "thumbs": 1.2, "markers": 1.0, "comparison": 0.8}
THINK_S = {"mcq": 8.0, "quality": 2.0, "thumbs": 3.0, "markers": 5.0, "comparison": 2.0}
MAX_SECONDS_SPENT = 3600.0
CARELESS_TIME_SHARE = 0.3
QUALITIES = ("good", "medium", "bad")


def _check_range(name: str, value: float, bounds: tuple[float, float]) -> None:
    if not bounds[0] <= value <= bounds[1]:
        raise ValueError(f"{name} must lie in [{bounds[0]}, {bounds[1]}], got {value}")


@dataclass(frozen=True, slots=True)
class LabelerNoise:
    """How one bot labeler errs (see the module docstring); each field in its range.

    Attributes:
        bias: added to every perceived quality, in quality points.
        noise_sd: standard deviation of the perception noise per look, in quality points.
        careless_rate: chance that a label is answered at random.
        pace: factor on the time spent per label (1: the average labeler).
        thumb_miss_rate: chance that a notable moment gets no thumb.
        thumb_false_per_min: thumbs given where nothing happened, per minute of episode.
        thumb_jitter_s: spread of a thumb's time around the moment plus reaction in [s].
        marker_notice_rate: chance that a wrong, missing or extra marker is corrected.
        marker_jitter_s: spread of a corrected marker's time in [s].
        temperature: τ of the comparison choice, in quality points.
        tie_margin: perceived difference below which a comparison is "can't tell".
    """

    bias: float = 0.0
    noise_sd: float = 0.8
    careless_rate: float = 0.03
    pace: float = 1.0
    thumb_miss_rate: float = 0.15
    thumb_false_per_min: float = 0.3
    thumb_jitter_s: float = 0.2
    marker_notice_rate: float = 0.8
    marker_jitter_s: float = 0.1
    temperature: float = 1.0
    tie_margin: float = 0.2

    def __post_init__(self) -> None:
        _check_range("bias", self.bias, BIAS_RANGE)
        _check_range("noise_sd", self.noise_sd, NOISE_SD_RANGE)
        _check_range("careless_rate", self.careless_rate, CARELESS_RATE_RANGE)
        _check_range("pace", self.pace, PACE_RANGE)
        _check_range("thumb_miss_rate", self.thumb_miss_rate, THUMB_MISS_RANGE)
        _check_range("thumb_false_per_min", self.thumb_false_per_min, THUMB_FALSE_RANGE_PER_MIN)
        _check_range("thumb_jitter_s", self.thumb_jitter_s, THUMB_JITTER_RANGE_S)
        _check_range("marker_notice_rate", self.marker_notice_rate, MARKER_NOTICE_RANGE)
        _check_range("marker_jitter_s", self.marker_jitter_s, MARKER_JITTER_RANGE_S)
        _check_range("temperature", self.temperature, TEMPERATURE_RANGE)
        _check_range("tie_margin", self.tie_margin, TIE_MARGIN_RANGE)


def sample_noise(seed: int) -> LabelerNoise:
    """A random labeler, the same for the same seed; each field uniform in its range."""
    rng = np.random.default_rng([seed, 0x1ABE1])

    def uniform(bounds: tuple[float, float]) -> float:
        return float(rng.uniform(*bounds))

    return LabelerNoise(
        bias=uniform(BIAS_RANGE),
        noise_sd=uniform(NOISE_SD_RANGE),
        careless_rate=uniform(CARELESS_RATE_RANGE),
        pace=uniform(PACE_RANGE),
        thumb_miss_rate=uniform(THUMB_MISS_RANGE),
        thumb_false_per_min=uniform(THUMB_FALSE_RANGE_PER_MIN),
        thumb_jitter_s=uniform(THUMB_JITTER_RANGE_S),
        marker_notice_rate=uniform(MARKER_NOTICE_RANGE),
        marker_jitter_s=uniform(MARKER_JITTER_RANGE_S),
        temperature=uniform(TEMPERATURE_RANGE),
        tie_margin=uniform(TIE_MARGIN_RANGE),
    )


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x)) if x > -50 else 0.0


def careless(noise: LabelerNoise, rng: np.random.Generator) -> bool:
    """Whether this label is answered at random."""
    return bool(rng.random() < noise.careless_rate)


def perceive(quality: float, noise: LabelerNoise, rng: np.random.Generator) -> float:
    """One look at a quality in [0, 10]: biased, noisy, clipped to [0, 10]."""
    seen = quality + noise.bias + float(rng.normal(0.0, noise.noise_sd))
    return float(np.clip(seen, 0.0, MAX_QUALITY))


def quality_label(
    quality: float, noise: LabelerNoise, rng: np.random.Generator, *, lazy: bool = False
) -> str:
    """good, medium or bad for an episode of this true quality (``lazy``: at random)."""
    if lazy:
        return QUALITIES[int(rng.integers(len(QUALITIES)))]
    seen = perceive(quality, noise, rng)
    return "good" if seen >= GOOD_FROM else "bad" if seen < BAD_BELOW else "medium"


def quality_band(quality: float) -> str:
    """What a labeler without noise answers for this quality."""
    return "good" if quality >= GOOD_FROM else "bad" if quality < BAD_BELOW else "medium"


def mcq_answers(
    questions: Sequence[Mapping[str, Any]],
    overall: float,
    subtasks: Sequence[float],
    noise: LabelerNoise,
    rng: np.random.Generator,
    *,
    lazy: bool = False,
) -> dict[str, bool]:
    """Yes or no to each rubric question ``{"key", "subtask", …}``: from the perceived
    quality of its subtask (``subtasks[k]``) or, for overall questions, of the episode
    (``lazy``: at random)."""
    if lazy:
        return {str(q["key"]): bool(rng.random() < 0.5) for q in questions}
    answers = {}
    for question in questions:
        index = question.get("subtask")
        truth = subtasks[index] if isinstance(index, int) and index < len(subtasks) else overall
        p_yes = _sigmoid((perceive(truth, noise, rng) - MAX_QUALITY / 2) / MCQ_SCALE)
        answers[str(question["key"])] = bool(rng.random() < p_yes)
    return answers


def comparison_winner(
    left: float, right: float, noise: LabelerNoise, rng: np.random.Generator, *, lazy: bool = False
) -> str:
    """left, right or tie ("can't tell") between episodes of these true qualities
    (``lazy``: left or right at random)."""
    if lazy:
        return "left" if rng.random() < 0.5 else "right"
    diff = perceive(left, noise, rng) - perceive(right, noise, rng)
    if abs(diff) < noise.tie_margin:
        return "tie"
    return "left" if rng.random() < _sigmoid(diff / noise.temperature) else "right"


def thumbs_events(
    moments: Sequence[Moment],
    duration_s: float,
    noise: LabelerNoise,
    rng: np.random.Generator,
    *,
    lazy: bool = False,
) -> list[dict[str, Any]]:
    """The thumbs ``{t_s, up, note}`` for an episode of ``duration_s`` [s] whose notable
    moments are ``moments`` (``ground_truth.thumbs_moments``), in time order (``lazy``:
    thumbs at random times only)."""
    end = max(duration_s, 0.0)
    events: list[dict[str, Any]] = []
    false_rate = noise.thumb_false_per_min
    if lazy:
        false_rate = max(false_rate, 1.0) * 2.0
    else:
        for moment in moments:
            if rng.random() < noise.thumb_miss_rate:
                continue
            t = moment.t_s + THUMB_REACTION_S + float(rng.normal(0.0, noise.thumb_jitter_s))
            note = moment.kind.replace("_", " ")
            at = round(float(np.clip(t, 0.0, end)), 3)
            events.append({"t_s": at, "up": moment.up, "note": note})
    for _ in range(int(rng.poisson(false_rate * end / 60.0))):
        t = float(rng.uniform(0.0, end))
        events.append({"t_s": round(t, 3), "up": bool(rng.random() < 0.5), "note": ""})
    return sorted(events, key=lambda e: float(e["t_s"]))


def corrected_markers(
    subtasks: Sequence[str],
    tutor: Sequence[Mapping[str, Any]],
    detected: Sequence[Mapping[str, Any]],
    duration_s: float,
    noise: LabelerNoise,
    rng: np.random.Generator,
    *,
    lazy: bool = False,
) -> list[dict[str, Any]]:
    """The labeler's full set of subtask markers ``{index, t_s}`` (``lazy``: the tutor's).

    Args:
        subtasks: the task's subtask names (a marker's index is its position here).
        tutor: the tutor's markers ``{name, t_s}`` (pressed while recording).
        detected: the simulator's detections ``{name, t_s}`` (the truth).
        duration_s: the episode's length in [s] (times are clipped to it).
    """
    pressed = _first_by_name(tutor)
    truth = _first_by_name(detected)
    markers = []
    for index, name in enumerate(subtasks):
        t_tutor, t_true = pressed.get(name), truth.get(name)
        wrong = (t_tutor is None) != (t_true is None) or (
            t_tutor is not None
            and t_true is not None
            and abs(t_tutor - t_true) > MARKER_TOLERANCE_S
        )
        if wrong and not lazy and rng.random() < noise.marker_notice_rate:
            if t_true is None:
                continue  # pressed, but never done: deleted
            t = t_true + float(rng.normal(0.0, noise.marker_jitter_s))
        elif t_tutor is not None:
            t = t_tutor
        else:
            continue
        markers.append({"index": index, "t_s": round(float(np.clip(t, 0.0, duration_s)), 3)})
    return markers


def _first_by_name(markers: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    found: dict[str, float] = {}
    for marker in markers:
        name, t = marker.get("name"), marker.get("t_s")
        if isinstance(name, str) and isinstance(t, int | float) and name not in found:
            found[name] = float(t)
    return found


def seconds_spent(
    kind: str, duration_s: float, noise: LabelerNoise, rng: np.random.Generator, *, lazy: bool
) -> float:
    """Time a person of this pace spends on one item of ``kind`` for an episode of
    ``duration_s`` [s] (comparisons: the longer of the two), in [s], at most 3600."""
    base = WATCH_SHARE[kind] * max(duration_s, 0.0) + THINK_S[kind]
    spent = noise.pace * base * float(rng.lognormal(0.0, 0.25))
    if lazy:
        spent *= CARELESS_TIME_SHARE
    return round(min(spent, MAX_SECONDS_SPENT), 3)
