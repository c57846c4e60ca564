"""Leaderboard metrics and the drift rule against cases computed by hand."""

from __future__ import annotations

import math

import pytest

from backend.leaderboards import metrics as m
from backend.leaderboards.metrics import EpisodeFacts, RatedLabel

DAY = 86400.0


def _ep(**kw: object) -> EpisodeFacts:
    base: dict[str, object] = {"started_s": 0.0, "duration_s": 60.0}
    return EpisodeFacts(**{**base, **kw})  # type: ignore[arg-type]


def test_success_counts_the_simulator_first_and_the_tutor_where_it_has_none() -> None:
    episodes = [
        _ep(success_detected=True, outcome="failure"),  # the simulator says success
        _ep(success_detected=False, outcome="success"),  # the tutor claimed it: no
        _ep(success_detected=None, outcome="success"),  # no check: the tutor's word
        _ep(success_detected=None, outcome="discard"),
    ]
    assert m.success_rate(episodes) == pytest.approx(2 / 4)
    # The tutor's own verdict, over success/failure only: success, failure, success.
    assert m.tutor_success_rate(episodes) == pytest.approx(2 / 3)
    assert m.success_rate([]) is None
    assert m.tutor_success_rate([_ep(outcome="discard")]) is None


def test_mean_reward_and_median_time_of_successful_episodes() -> None:
    episodes = [
        _ep(reward=8.0, duration_s=30.0, success_detected=True),
        _ep(reward=None, duration_s=50.0, success_detected=True),
        _ep(reward=2.0, duration_s=10.0, success_detected=False),  # failed: not timed
        _ep(reward=5.0, duration_s=40.0, success_detected=True),
    ]
    assert m.mean_reward(episodes) == pytest.approx(5.0)  # (8 + 2 + 5) / 3
    assert m.median_success_s(episodes) == pytest.approx(40.0)  # of 30, 50, 40
    assert m.mean_reward([_ep()]) is None
    assert m.median_success_s([_ep(success_detected=False)]) is None


def test_episodes_per_hour_of_teleop_time() -> None:
    assert m.episodes_per_hour(6, 1800.0) == pytest.approx(12.0)
    assert m.episodes_per_hour(3, 0.0) is None


def test_mistakes_fumbles_per_episode_and_thumbs_downs_per_minute() -> None:
    episodes = [
        _ep(fumbles=2, thumbs_down=1.5, duration_s=30.0),
        _ep(fumbles=0, thumbs_down=None, duration_s=600.0),  # nobody gave thumbs
        _ep(fumbles=None, thumbs_down=0.5, duration_s=90.0),  # moments unknown
    ]
    assert m.fumbles_per_episode(episodes) == pytest.approx(1.0)  # (2 + 0) / 2
    # (1.5 + 0.5) downs over (30 + 90) s = 2 minutes: one per minute.
    assert m.thumbs_down_per_min(episodes) == pytest.approx(1.0)
    assert m.thumbs_down_per_min([_ep()]) is None
    assert m.fumbles_per_episode([_ep()]) is None


def test_drift_needs_enough_items_a_large_difference_and_two_standard_errors() -> None:
    # 6 recent at 1.0, 6 before at 0.0: Δ = 1, SE = 0 → flagged, up.
    up = m.drift([1.0] * 6, [0.0] * 6, 0.15)
    assert (up.recent, up.history, up.delta, up.flagged, up.direction) == (
        1.0,
        0.0,
        1.0,
        True,
        "up",
    )
    assert (up.recent_n, up.history_n) == (6, 6)
    # Four recent items only: never flagged, whatever the difference.
    few = m.drift([1.0] * 4, [0.0] * 6, 0.15)
    assert few.delta == 1.0 and not few.flagged and few.direction is None
    # Rewards 5 recent [4, 5, 6, 4, 6] (mean 5, s² 1) vs 5 before [7, 8, 6, 7, 7] (mean 7,
    # s² 0.5): Δ = −2 ≥ 1 point; SE = √(1/5 + 0.5/5) = 0.548, 2·SE = 1.10 < 2 → flagged.
    down = m.drift([4.0, 5.0, 6.0, 4.0, 6.0], [7.0, 8.0, 6.0, 7.0, 7.0], m.REWARD_DRIFT)
    assert down.delta == pytest.approx(-2.0)
    assert down.flagged and down.direction == "down"
    # The same means but noisy: recent [0, 10, 5, 0, 10] (s² 25), before [7] × 5:
    # Δ = −2, SE = √(25/5) = 2.24, 2·SE = 4.47 > 2 → not flagged (noise).
    noisy = m.drift([0.0, 10.0, 5.0, 0.0, 10.0], [7.0] * 5, m.REWARD_DRIFT)
    assert noisy.delta == pytest.approx(-2.0) and not noisy.flagged
    # Large enough in standard errors, too small in points: Δ = 0.5 < 1.
    small = m.drift([7.5] * 5, [7.0] * 5, m.REWARD_DRIFT)
    assert small.delta == pytest.approx(0.5) and not small.flagged
    # An empty side: no delta.
    empty = m.drift([], [1.0] * 6, 0.1)
    assert empty.recent is None and empty.delta is None and not empty.flagged


def test_rate_drift_is_relative_to_history() -> None:
    # 20 labels/h before, 12 now: −40 % of history ≥ 30 % → flagged, down.
    slower = m.rate_drift(12.0, 20.0, 10, 10)
    assert slower.delta == pytest.approx(-8.0) and slower.flagged and slower.direction == "down"
    assert not m.rate_drift(16.0, 20.0, 10, 10).flagged  # −20 %
    assert not m.rate_drift(12.0, 20.0, 4, 10).flagged  # too few recent labels
    assert not m.rate_drift(None, 20.0, 0, 10).flagged


def test_split_by_time_and_the_trend_windows() -> None:
    now = 100 * DAY
    recent, history = m.split_by_time(
        ["a", "b", "c"], [now - DAY, now - 8 * DAY, now - 7 * DAY], now - 7 * DAY
    )
    assert (recent, history) == (["a", "c"], ["b"])

    episodes = [
        _ep(started_s=now - 1 * DAY, success_detected=True, reward=9.0),
        _ep(started_s=now - 2 * DAY, success_detected=False, reward=3.0),
        _ep(started_s=now - 10 * DAY, success_detected=True),
        _ep(started_s=now - 30 * DAY, success_detected=True),  # before the 3 windows
    ]
    buckets = m.trend(episodes, now, 7 * DAY, buckets=3)
    assert [b.start_s for b in buckets] == [now - 21 * DAY, now - 14 * DAY, now - 7 * DAY]
    assert [b.episodes for b in buckets] == [0, 1, 2]
    assert [b.success_rate for b in buckets] == [None, 1.0, 0.5]
    assert [b.mean_reward for b in buckets] == [None, None, 6.0]
    with pytest.raises(ValueError, match="window_s > 0"):
        m.trend(episodes, now, 0.0)


def _label(
    kind: str, item: str, who: int, payload: dict[str, object], at: float = 0.0
) -> RatedLabel:
    return RatedLabel(kind, item, who, payload, at)


def test_gold_and_peer_scores_per_label() -> None:
    labels = [
        _label("quality", "e1", 1, {"quality": "good"}, 10.0),
        _label("quality", "e1", 2, {"quality": "bad"}, 11.0),
        _label("quality", "e1", 3, {"quality": "good"}, 12.0),
        _label("quality", "e2", 1, {"quality": "bad"}, 13.0),  # nobody else: no peer score
        _label("mcq", "e1", 1, {"answers": {"a": True, "b": True}}, 14.0),
        _label("mcq", "e1", 2, {"answers": {"a": True, "b": False}}, 15.0),
    ]
    gold = {("e1", "quality"): {"quality": "good"}, ("e2", "quality"): {"quality": "good"}}
    scored = m.gold_scores(labels, gold)
    assert {who: [(x.at_s, x.score) for x in v] for who, v in scored.items()} == {
        1: [(10.0, 1.0), (13.0, 0.0)],
        2: [(11.0, 0.0)],
        3: [(12.0, 1.0)],
    }
    peers = m.peer_scores(labels)
    # Labeler 1: quality on e1 agrees with 3, not 2 → 0.5; mcq on e1 with 2 → 1 of 2 = 0.5.
    assert sorted((x.at_s, x.score) for x in peers[1]) == [(10.0, 0.5), (14.0, 0.5)]
    # Labeler 2: quality disagrees with both → 0; mcq → 0.5.
    assert sorted((x.at_s, x.score) for x in peers[2]) == [(11.0, 0.0), (15.0, 0.5)]
    assert [(x.at_s, x.score) for x in peers[3]] == [(12.0, 0.5)]
    assert math.isclose(m.mean(x.score for x in peers[1]) or 0.0, 0.5)
