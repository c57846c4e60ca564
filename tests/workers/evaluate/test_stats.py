"""The evaluation statistics against hand-computed values."""

from __future__ import annotations

import pytest

from workers.evaluate.stats import median_time_s, subtask_rates, wilson_interval


def test_wilson_interval_matches_hand_computed_values() -> None:
    # 5 of 10: centre 0.5, half-width 1.96/1.384 * sqrt(0.025 + 0.0096) = 0.2634.
    low, high = wilson_interval(5, 10)
    assert low == pytest.approx(0.2366, abs=1e-4)
    assert high == pytest.approx(0.7634, abs=1e-4)
    # 0 of 10: the interval is not empty; its top is z²/n / (1 + z²/n) = 0.2775.
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    # 81 of 100 (the target): (0.7222, 0.8749).
    assert wilson_interval(81, 100) == pytest.approx((0.7222, 0.8749), abs=1e-4)


def test_wilson_interval_refuses_impossible_counts() -> None:
    with pytest.raises(ValueError, match="trials must be at least 1"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match=r"successes must lie in \[0, 3\], got 4"):
        wilson_interval(4, 3)


def test_subtask_rates_and_median_time() -> None:
    done = [["grasp", "lift"], ["grasp"], []]
    assert subtask_rates(done, ["grasp", "lift", "place"]) == pytest.approx(
        {"grasp": 2 / 3, "lift": 1 / 3, "place": 0.0}
    )
    assert median_time_s([7.0, None, 9.0, 8.5]) == 8.5
    assert median_time_s([None, None]) is None
