"""Shaping: progress over subtask segments and thumbs, and the per-frame reward (DF1 §4.4).

Hand-computed cases first, then properties over random episodes: the sums, progress that
never falls without thumbs-downs and never below 0, and the same curve at 25 Hz and 50 Hz.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.rewards.shaping import (
    R_MAX,
    ShapingError,
    Thumb,
    choose_markers,
    frame_edges,
    mcq_subtask_scores,
    progress_track,
    reward_track,
    segments_from_markers,
    uniform_progress,
)

SECONDS_10_AT_1HZ = np.arange(10.0)  # frames at 0..9 s: each stands for 1 s of [-0.5, 9.5]


def test_uniform_fallback_and_reward_track_by_hand() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0])
    prog = progress_track(t, 8.0)
    np.testing.assert_allclose(prog, [2.0, 2.0, 2.0, 2.0])  # R / T
    np.testing.assert_allclose(uniform_progress(t, 8.0), prog)
    # r_t = 2 − 10/4, and + 8 on the last frame
    np.testing.assert_allclose(reward_track(prog, 8.0), [-0.5, -0.5, -0.5, 7.5])
    assert reward_track(prog, 8.0).sum() == pytest.approx(2 * 8.0 - R_MAX)


def test_each_segment_gets_its_share_of_R_uniformly_over_its_time() -> None:
    # Cut at 4.5 s, scores 3 : 1 -> shares 0.75 over [-0.5, 4.5] and 0.25 over [4.5, 9.5].
    prog = progress_track(SECONDS_10_AT_1HZ, 10.0, [4.5], [3.0, 1.0])
    np.testing.assert_allclose(prog, [1.5] * 5 + [0.5] * 5)
    # An unknown score takes the mean of the known ones: 2 : 2.
    even = progress_track(SECONDS_10_AT_1HZ, 10.0, [4.5], [math.nan, 2.0])
    np.testing.assert_allclose(even, [1.0] * 10)
    # No positive score at all: uniform in time.
    np.testing.assert_allclose(progress_track(SECONDS_10_AT_1HZ, 10.0, [4.5], [0, 0]), even)


def test_markers_make_segments_and_nothing_is_gained_after_the_last_subtask() -> None:
    cuts, scores = segments_from_markers({1: 6.5, 0: 2.5}, [10.0, 10.0])
    np.testing.assert_allclose(cuts, [2.5, 6.5])
    np.testing.assert_allclose(scores, [10.0, 10.0, 0.0])
    prog = progress_track(SECONDS_10_AT_1HZ, 6.0, cuts, scores)
    # [-0.5, 2.5]: 3 s for half of 6; [2.5, 6.5]: 4 s for the other half; then flat.
    np.testing.assert_allclose(prog, [1.0] * 3 + [0.75] * 4 + [0.0] * 3)


def test_the_time_after_the_last_marker_belongs_to_the_subtasks_not_done() -> None:
    cuts, scores = segments_from_markers({0: 2.5}, [8.0, 2.0, 4.0])
    np.testing.assert_allclose(cuts, [2.5])
    np.testing.assert_allclose(scores, [8.0, 3.0])  # the tail: mean of 2 and 4
    cuts, scores = segments_from_markers({}, [8.0, None])
    assert cuts.shape == (0,) and scores.tolist() == [1.0]
    _, unknown = segments_from_markers({0: 1.0}, [None, None])
    assert np.isnan(unknown).all()
    with pytest.raises(ShapingError, match=r"\[0, 2\); got \[2\]"):
        segments_from_markers({2: 1.0}, [1.0, 1.0])


def test_a_thumbs_up_bump_by_hand() -> None:
    # A narrow bump of area 0.25 inside frame 4's second: 0.1 + 0.25 there, 1.25 in all.
    up = [Thumb(4.0, up=True)]
    prog = progress_track(SECONDS_10_AT_1HZ, 10.0, thumbs=up, width_s=0.01, bump_share=0.25)
    expected = np.full(10, 0.8)
    expected[4] = 2.8  # 10 · 0.35 / 1.25
    np.testing.assert_allclose(prog, expected, atol=1e-9)


def test_a_thumbs_down_takes_back_only_progress_already_made() -> None:
    # At 0 s only 0.05 of progress exists (half of frame 0); the 0.25 bump is held at 0
    # there, so about 0.05 is lost in all: frame 0 keeps ~0, the rest is 0.95 → R.
    down = [Thumb(0.0, up=False)]
    prog = progress_track(SECONDS_10_AT_1HZ, 9.5, thumbs=down, width_s=0.01, bump_share=0.25)
    assert np.cumsum(prog).min() >= -1e-12
    assert prog[0] == pytest.approx(0.5, abs=0.05)
    np.testing.assert_allclose(prog[1:], 1.0, atol=0.01)
    assert prog.sum() == pytest.approx(9.5)


def test_downs_together_take_back_at_most_half_the_progress() -> None:
    # Twenty downs of 0.05 mid-episode would remove everything; capped at half of it.
    downs = [Thumb(7.0, up=False)] * 20
    prog = progress_track(SECONDS_10_AT_1HZ, 10.0, thumbs=downs, width_s=0.01)
    value = np.cumsum(prog)
    assert value[-1] == pytest.approx(10.0)
    # Through frame 6 (to 6.5 s) 0.7 of the progress is made; 0.5 is left at the end.
    assert value[6] / value[-1] == pytest.approx(0.7 / 0.5, rel=1e-6)


def test_labelers_corrections_win_over_the_tutor_and_the_tutor_over_detection() -> None:
    tutor, detected = {0: 2.0, 1: 5.0}, {0: 2.2, 1: 5.4, 2: 8.0}
    assert choose_markers([], {}, detected) == detected
    assert choose_markers([], tutor, detected) == tutor
    labelers = [{0: 2.1, 1: 5.5}, {0: 2.3, 2: 8.1}, {0: 2.2, 1: 5.3}]
    # Subtask 2 is marked by one of three: left out; medians of the others.
    assert choose_markers(labelers, tutor, detected) == {0: 2.2, 1: 5.4}
    assert choose_markers([{}], tutor, detected) == {}  # a labeler deleted them all


def test_mcq_subtask_scores_average_each_subtask_over_labelers() -> None:
    questions = [
        {"key": "a", "weight": 1.0, "subtask": 0},
        {"key": "b", "weight": 3.0, "subtask": 0},
        {"key": "c", "weight": 1.0, "subtask": 1},
        {"key": "d", "weight": 2.0, "subtask": None},
    ]
    answers = [{"a": True, "b": False, "c": True}, {"a": True, "b": True, "c": False}]
    # subtask 0: (2.5 + 10) / 2; subtask 1: (10 + 0) / 2; subtask 2 has no question.
    assert mcq_subtask_scores(questions, answers, 3) == [6.25, 5.0, None]
    assert mcq_subtask_scores(questions, [], 2) == [None, None]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"t_s": [0.0, 0.0]}, "strictly increasing"),
        ({"t_s": [[0.0]]}, r"shape \(T,\)"),
        ({"R": -1.0}, "R must be"),
        ({"cuts_s": [1.0]}, "one segment score more than cuts"),
        ({"cuts_s": [2.0, 1.0], "segment_scores": [1, 1, 1]}, "non-decreasing"),
        ({"segment_scores": [-1.0]}, "≥ 0"),
        ({"width_s": 0.0}, "width_s"),
        ({"max_down_share": 1.0}, r"\[0, 1\)"),
    ],
)
def test_bad_input_says_what_is_expected(kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"t_s": [0.0, 1.0], "R": 5.0, **kwargs}
    with pytest.raises(ShapingError, match=message):
        progress_track(**args)


def test_frame_edges_give_every_frame_its_time() -> None:
    np.testing.assert_allclose(frame_edges([0.0, 1.0, 3.0]), [-0.5, 0.5, 2.0, 4.0])
    np.testing.assert_allclose(frame_edges([2.0]), [1.5, 2.5])
    assert progress_track([2.0], 7.0).tolist() == [7.0]


# Properties over random episodes: a duration, subtask cuts, scores and thumbs.
episodes = st.fixed_dictionaries(
    {
        "duration_s": st.floats(4.0, 40.0),
        "R": st.floats(0.0, 10.0),
        "cut_shares": st.lists(st.floats(0.1, 0.9), max_size=4),
        "scores": st.lists(st.floats(0.0, 10.0) | st.just(math.nan), min_size=5, max_size=5),
        "thumbs": st.lists(
            st.tuples(st.floats(0.0, 1.0), st.booleans(), st.floats(0.0, 1.0)), max_size=8
        ),
        "width_s": st.floats(0.1, 2.0),
    }
)


def _track(episode: dict[str, object], hz: float, *, ups_only: bool = False) -> np.ndarray:
    duration = float(episode["duration_s"])
    t = np.arange(0.0, duration, 1.0 / hz)
    cuts = sorted(duration * s for s in episode["cut_shares"])
    scores = list(episode["scores"])[: len(cuts) + 1]
    thumbs = [Thumb(at * duration, up or ups_only, weight) for at, up, weight in episode["thumbs"]]
    return progress_track(t, float(episode["R"]), cuts, scores, thumbs, float(episode["width_s"]))


@settings(max_examples=150, deadline=None)
@given(episodes, st.sampled_from([10.0, 25.0, 50.0]))
def test_progress_sums_to_R_and_the_reward_to_2R_minus_R_max(
    episode: dict[str, object], hz: float
) -> None:
    prog = _track(episode, hz)
    R = float(episode["R"])
    assert np.isfinite(prog).all()
    assert prog.sum() == pytest.approx(R, abs=1e-9)
    r = reward_track(prog, R)
    assert r.sum() == pytest.approx(2 * R - R_MAX, abs=1e-9)
    np.testing.assert_allclose(r[:-1], prog[:-1] - R_MAX / prog.shape[0])


@settings(max_examples=150, deadline=None)
@given(episodes)
def test_progress_never_falls_without_downs_and_never_goes_below_zero(
    episode: dict[str, object],
) -> None:
    assert (_track(episode, 50.0, ups_only=True) >= 0.0).all()
    assert (np.cumsum(_track(episode, 50.0)) >= -1e-9).all()


@settings(max_examples=150, deadline=None)
@given(episodes)
def test_the_track_scales_with_R(episode: dict[str, object]) -> None:
    doubled = {**episode, "R": 2.0 * float(episode["R"])}
    np.testing.assert_allclose(_track(doubled, 25.0), 2.0 * _track(episode, 25.0), atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(episodes)
def test_the_same_episode_at_25_and_50_hz_has_the_same_cumulative_progress(
    episode: dict[str, object],
) -> None:
    duration = float(episode["duration_s"])
    t25, t50 = np.arange(0.0, duration, 1 / 25), np.arange(0.0, duration, 1 / 50)
    prog25, prog50 = _track(episode, 25.0), _track(episode, 50.0)
    # The progress made by the end of each 25 Hz frame, read off the 50 Hz track at the
    # same time, agrees within one 50 Hz frame's progress, and half a frame's more: the two
    # tracks span their frames' edges, which start and end 10 ms apart.
    ends = frame_edges(t25)[1:-1]
    value50 = np.concatenate(([0.0], np.cumsum(prog50)))
    read = np.interp(ends, frame_edges(t50), value50)
    one_frame = np.abs(prog50).max()
    np.testing.assert_allclose(read, np.cumsum(prog25)[:-1], atol=1.5 * one_frame + 1e-9)
