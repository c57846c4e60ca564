"""A bot labeler's noise model: seeded, within its ranges, and erring the documented way."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.labeling.ground_truth import Moment
from bots import labeler_noise as nm
from bots.labeler_noise import LabelerNoise

CAREFUL = LabelerNoise(
    bias=0.0,
    noise_sd=0.3,
    careless_rate=0.0,
    thumb_miss_rate=0.05,
    thumb_false_per_min=0.0,
    thumb_jitter_s=0.1,
    marker_notice_rate=1.0,
    temperature=0.5,
    tie_margin=0.0,
)


def test_the_same_seed_gives_the_same_labeler_and_out_of_range_fields_are_refused() -> None:
    assert nm.sample_noise(4) == nm.sample_noise(4) != nm.sample_noise(5)
    with pytest.raises(ValueError, match=r"noise_sd must lie in \[0.3, 2.0\], got 5"):
        LabelerNoise(noise_sd=5)


def test_quality_labels_follow_the_thresholds_and_a_bias_shifts_them() -> None:
    rng = np.random.default_rng(0)
    assert {nm.quality_label(9.5, CAREFUL, rng) for _ in range(50)} == {"good"}
    assert {nm.quality_label(1.0, CAREFUL, rng) for _ in range(50)} == {"bad"}
    assert {nm.quality_label(5.5, CAREFUL, rng) for _ in range(50)} == {"medium"}
    harsh = dataclasses.replace(CAREFUL, bias=-1.5)
    assert {nm.quality_label(8.0, harsh, rng) for _ in range(50)} == {"medium"}
    lazy = {nm.quality_label(9.5, CAREFUL, rng, lazy=True) for _ in range(100)}
    assert lazy == {"good", "medium", "bad"}


def test_mcq_answers_follow_the_quality_of_each_question_subtask() -> None:
    questions = [{"key": "grasped", "subtask": 0}, {"key": "placed", "subtask": 1},
                 {"key": "overall", "subtask": None}]  # fmt: skip
    rng = np.random.default_rng(1)
    answers = [nm.mcq_answers(questions, 9.0, [10.0, 0.0], CAREFUL, rng) for _ in range(200)]

    def yes(key: str) -> float:
        return sum(a[key] for a in answers) / len(answers)

    assert yes("grasped") > 0.95 and yes("overall") > 0.9 and yes("placed") < 0.05


def test_comparisons_pick_the_better_episode_more_often_the_larger_the_gap() -> None:
    rng = np.random.default_rng(2)
    noisy = nm.sample_noise(0)

    def share_left(left: float, right: float) -> float:
        picks = [nm.comparison_winner(left, right, noisy, rng) for _ in range(2000)]
        return picks.count("left") / len(picks)

    assert share_left(9.0, 3.0) > share_left(9.0, 8.0) > 0.5 > share_left(8.0, 9.0)


def test_thumbs_land_near_each_moment_within_the_episode() -> None:
    moments = [Moment(2.0, "fumble", 1), Moment(3.0, "clean_grasp", 1), Moment(9.95, "drop")]
    rng = np.random.default_rng(3)
    for _ in range(20):
        events = nm.thumbs_events(moments, 10.0, CAREFUL, rng)
        assert all(0.0 <= e["t_s"] <= 10.0 for e in events)
        for event in events:
            nearest = min(moments, key=lambda m: abs(m.t_s - event["t_s"]))
            assert abs(event["t_s"] - nearest.t_s - nm.THUMB_REACTION_S) < 0.6
            assert event["up"] == nearest.up


def test_a_wrong_tutor_marker_is_corrected_and_a_close_one_is_kept() -> None:
    subtasks = ["grasp_object", "lift_object", "place_in_tote"]
    tutor = [{"name": "grasp_object", "t_s": 2.1}, {"name": "lift_object", "t_s": 6.0},
             {"name": "place_in_tote", "t_s": 7.0}]  # fmt: skip
    detected = [{"name": "grasp_object", "t_s": 2.0}, {"name": "lift_object", "t_s": 3.0}]
    rng = np.random.default_rng(4)
    markers = nm.corrected_markers(subtasks, tutor, detected, 8.0, CAREFUL, rng)
    assert [m["index"] for m in markers] == [0, 1]  # the press never done is deleted
    assert markers[0]["t_s"] == 2.1  # within tolerance: the tutor's stays
    assert abs(markers[1]["t_s"] - 3.0) < 0.5  # moved to what happened
    lazy = nm.corrected_markers(subtasks, tutor, detected, 8.0, CAREFUL, rng, lazy=True)
    assert [m["t_s"] for m in lazy] == [2.1, 6.0, 7.0]


def test_time_per_label_grows_with_the_episode_and_stays_below_an_hour() -> None:
    rng = np.random.default_rng(5)
    short = np.median([nm.seconds_spent("mcq", 10.0, CAREFUL, rng, lazy=False) for _ in range(99)])
    long = np.median([nm.seconds_spent("mcq", 60.0, CAREFUL, rng, lazy=False) for _ in range(99)])
    assert 10.0 < short < long
    assert nm.seconds_spent("thumbs", 1e6, CAREFUL, rng, lazy=False) == 3600.0
