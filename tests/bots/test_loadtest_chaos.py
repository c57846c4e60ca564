"""``dfactory loadtest --chaos``: the drill schedule and its summary (the run itself is a
command: docs/benchmarks.md, "Load test")."""

from __future__ import annotations

import itertools

import pytest

from bots.loadtest.chaos import (
    DRILLS,
    LEAD_FRACTION,
    TAIL_FRACTION,
    DrillResult,
    schedule_drills,
    summarize_drills,
)


def test_every_drill_runs_once_inside_the_window_apart_from_the_others() -> None:
    drills = schedule_drills(120.0, seed=3)
    assert sorted(d.process for d in drills) == sorted(DRILLS)
    times = sorted(d.at_s for d in drills)
    assert times[0] >= 120.0 * LEAD_FRACTION
    assert times[-1] <= 120.0 * (1.0 - TAIL_FRACTION)
    slot_s = 120.0 * (1.0 - LEAD_FRACTION - TAIL_FRACTION) / len(DRILLS)
    assert all(b - a >= slot_s / 2.0 - 1e-6 for a, b in itertools.pairwise(times))


def test_the_schedule_is_the_seeds() -> None:
    assert schedule_drills(90.0, seed=7) == schedule_drills(90.0, seed=7)
    assert schedule_drills(90.0, seed=7) != schedule_drills(90.0, seed=8)


@pytest.mark.parametrize(
    ("drills", "message"),
    [(["shard", "disk"], "unknown drills"), (["api", "api"], "at most once")],
)
def test_a_bad_drill_list_is_refused(drills: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        schedule_drills(120.0, seed=0, drills=drills)


def test_a_window_too_short_for_the_drills_says_how_long_it_must_be() -> None:
    with pytest.raises(ValueError, match="give at least"):
        schedule_drills(10.0, seed=0)


def test_a_drill_that_did_not_recover_fails_the_summary() -> None:
    results = [DrillResult("api", 10.0, 42, 3.5, 1), DrillResult("worker", 30.0, 43, None, 2)]
    summary = summarize_drills(results)
    assert summary["drills_recovered"] is False
    assert summary["drill_recovery_max_s"] == 3.5
    assert [d["process"] for d in summary["drills"]] == ["api", "worker"]
