"""`dfactory bench queue` hands robots between tutors on a private stack and reports it."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

BENCH_QUEUE = (sys.executable, "-m", "cli", "bench", "queue")


def _report(*args: str) -> dict[str, Any]:
    result = subprocess.run(
        [*BENCH_QUEUE, *args], capture_output=True, text=True, timeout=180, check=True
    )
    report: dict[str, Any] = json.loads(result.stdout.strip().splitlines()[-1])
    return report


def test_bench_queue_measures_every_handoff_without_errors() -> None:
    report = _report(
        "--robots", "2", "--handoffs", "6", "--hold-min-s", "0.1", "--hold-max-s", "0.3"
    )
    assert report["tutors"] == 4 and report["handoffs"] >= 6
    assert report["errors"] == 0, report["error_samples"]
    assert 0 < report["assignment_delay_p50_ms"] <= report["assignment_delay_max_ms"]


def test_bench_queue_shift_start_assigns_every_tutor() -> None:
    report = _report("--robots", "2", "--shift-start")
    assert report["mode"] == "shift_start" and report["assigned"] == report["tutors"] == 2
    assert 0 < report["join_to_assigned_p50_ms"] <= report["join_to_assigned_max_ms"]


def test_bench_queue_refuses_a_hold_range_that_ends_before_it_starts() -> None:
    result = subprocess.run(
        [*BENCH_QUEUE, "--hold-min-s", "3", "--hold-max-s", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "--hold-max-s" in result.stderr
