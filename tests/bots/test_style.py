"""Operator styles are seeded, stay in their documented ranges and warp time as stated."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from bots import style as st
from bots.style import OperatorStyle, sample_style

RANGES = {
    "speed": st.SPEED_RANGE,
    "transit_gain": st.TRANSIT_GAIN_RANGE,
    "approach_gain": st.APPROACH_GAIN_RANGE,
    "reaction_s": st.REACTION_RANGE_S,
    "pause_rate_hz": st.PAUSE_RATE_RANGE_HZ,
    "pause_max_s": st.PAUSE_MAX_RANGE_S,
    "regrasp_probability": st.REGRASP_PROBABILITY_RANGE,
    "wrong_press_probability": st.WRONG_PRESS_PROBABILITY_RANGE,
    "failure_probability": st.FAILURE_PROBABILITY_RANGE,
    "press_delay_s": st.PRESS_DELAY_RANGE_S,
}


def test_the_same_seed_gives_the_same_style_and_others_differ() -> None:
    assert sample_style(7) == sample_style(7)
    assert len({sample_style(seed) for seed in range(20)}) == 20


def test_sampled_styles_stay_in_range_and_cover_slow_and_fast_operators() -> None:
    styles = [sample_style(seed) for seed in range(400)]
    for name, (low, high) in RANGES.items():
        values = np.array([getattr(s, name) for s in styles])
        assert values.min() >= low and values.max() <= high, name
    speeds = np.array([s.speed for s in styles])
    assert speeds.min() < 0.6 and speeds.max() > 1.7
    # Log-uniform: as many operators below 1x as above.
    assert 0.4 < np.mean(speeds < 1.0) < 0.6


def test_a_style_outside_its_range_is_refused_with_the_range() -> None:
    with pytest.raises(ValueError, match=r"speed must lie in \[0.5, 2.0\], got 3"):
        OperatorStyle(speed=3)


def test_pace_is_fast_in_transit_and_slow_near_objects() -> None:
    style = OperatorStyle(speed=1.0, transit_gain=1.4, approach_gain=0.5)
    assert st.pace(style, 0.5) == pytest.approx(1.4)
    assert st.pace(style, 0.01) == pytest.approx(0.5)
    between = st.pace(style, (st.NEAR_M + st.FAR_M) / 2)
    assert 0.5 < between < 1.4
    fastest = dataclasses.replace(style, speed=2.0, transit_gain=1.5)
    assert st.pace(fastest, 1.0) == st.MAX_RATE


def test_pauses_start_with_the_reaction_time_and_do_not_overlap() -> None:
    style = OperatorStyle(reaction_s=0.8, pause_rate_hz=0.15, pause_max_s=2.0)
    pauses = st.sample_pauses(style, np.random.default_rng(1), horizon_s=120.0)
    assert pauses[0] == st.Pause(0.0, 0.8)
    assert len(pauses) > 5
    for before, after in itertools.pairwise(pauses):
        assert after.start_s >= before.end_s
        assert st.PAUSE_MIN_S <= after.duration_s <= 2.0
    assert st.is_paused(pauses, 0.5) and not st.is_paused(pauses, pauses[0].end_s)


def test_mistakes_follow_their_probabilities() -> None:
    careless = OperatorStyle(failure_probability=0.15, wrong_press_probability=0.15)
    rng = np.random.default_rng(3)
    plans = [st.plan_episode(careless, rng, 8.0) for _ in range(2000)]
    give_ups = np.mean([p.give_up_at_s is not None for p in plans])
    early = np.mean([p.early_press_at_s is not None for p in plans])
    assert 0.12 < give_ups < 0.18 and 0.12 < early < 0.18
    careful = OperatorStyle(failure_probability=0.0, wrong_press_probability=0.0)
    assert st.plan_episode(careful, rng, 8.0) == st.EpisodePlan(None, None)


def test_a_fumble_rises_closes_on_nothing_reopens_and_comes_back() -> None:
    speed = 1.25
    total = st.fumble_duration_s(speed)
    samples = [st.fumble_pose(t, speed) for t in np.linspace(0.0, total - 1e-6, 200)]
    assert all(s is not None for s in samples)
    heights = [s[0] for s in samples if s is not None]
    closed = [s[1] for s in samples if s is not None]
    assert max(heights) == pytest.approx(st.FUMBLE_LIFT_M)
    assert heights[0] == 0.0 and heights[-1] < 1e-3
    assert any(closed) and not closed[0] and not closed[-1]
    assert st.fumble_pose(total + 1e-6, speed) is None


def test_clumsy_styles_are_seeded_and_sit_at_the_slow_careless_end_of_every_range() -> None:
    assert st.clumsy_style(3) == st.clumsy_style(3) != st.clumsy_style(4)
    for seed in range(100):
        style = st.clumsy_style(seed)
        assert st.CLUMSY_SPEED_RANGE[0] <= style.speed <= st.CLUMSY_SPEED_RANGE[1]
        assert style.regrasp_probability >= st.CLUMSY_REGRASP_PROBABILITY_RANGE[0]
        assert style.pause_rate_hz >= st.CLUMSY_PAUSE_RATE_RANGE_HZ[0]
        assert style.failure_probability >= st.CLUMSY_FAILURE_PROBABILITY_RANGE[0]
