"""The needs-help experiment on real rollouts: the expert raises no alarm, injected faults
are caught by the detector made for them, and the summary says so per source."""

from __future__ import annotations

import pytest

from workers.evaluate.help_experiment import run_needs_help_experiment


def test_faults_are_caught_and_the_expert_raises_no_false_alarm() -> None:
    summary = run_needs_help_experiment(
        tasks=["pick_place"],
        baselines=["expert", "expert_freeze", "expert_drop"],
        episodes=4,
        robots=4,
    )
    expert = summary["sources"]["expert"]["pick_place"]
    assert expert["successes"] == 4
    assert all(row["false_alarms"] == 0 for row in expert["detectors"].values())

    frozen = summary["sources"]["expert_freeze"]["pick_place"]
    assert frozen["failures"] == 4
    assert frozen["detectors"]["arms_stuck"]["recall"] == 1.0
    assert frozen["detectors"]["combined"]["reasons"] == {"arms_stuck": 4}
    assert frozen["detectors"]["combined"]["lead_s_median"] > 10.0, "well before the budget"

    dropped = summary["sources"]["expert_drop"]["pick_place"]
    assert dropped["detectors"]["object_dropped"]["recall"] == 1.0
    assert dropped["detectors"]["combined"]["reasons"] == {"object_dropped": 4}
    assert summary["overall"]["episodes"] == 12


def test_an_unknown_baseline_is_refused_with_the_valid_ones() -> None:
    with pytest.raises(
        ValueError, match=r"unknown baseline 'lazy'; valid baselines are \['expert'"
    ):
        run_needs_help_experiment(tasks=["pick_place"], baselines=["lazy"], episodes=1)
