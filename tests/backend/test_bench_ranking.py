"""`dfactory bench ranking` ranks simulated episodes with random and active pairing."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

BENCH_RANKING = (sys.executable, "-m", "cli", "bench", "ranking")


def _report(*args: str) -> dict[str, Any]:
    result = subprocess.run(
        [*BENCH_RANKING, *args], capture_output=True, text=True, timeout=180, check=True
    )
    report: dict[str, Any] = json.loads(result.stdout.strip().splitlines()[-1])
    return report


def test_bench_ranking_reports_both_pairings_on_the_same_episodes() -> None:
    report = _report("--episodes", "12", "--seeds", "1", "--max-comparisons", "300", "--json")
    assert report["episodes"] == 12 and report["max_comparisons"] == 300
    for strategy in ("random", "active"):
        seed = report["per_seed"][0][strategy]
        assert seed["comparisons_made"] >= 200
        assert -1.0 <= report["tau_at_budget"][strategy]["200"] <= 1.0
        assert report["next_pair_ms"][strategy]["p50"] > 0
        assert report["next_pair_ms_at_500"][strategy]["p50"] > 0
    for key in ("labels_to_tau90_random", "labels_to_tau90_active", "ratio"):
        assert key in report
    assert len(report["machine_probe_us"]) == 2


def test_bench_ranking_refuses_an_unknown_quality_distribution() -> None:
    result = subprocess.run(
        [*BENCH_RANKING, "--qualities", "gaussian"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "expected one of uniform, recorded" in result.stderr
