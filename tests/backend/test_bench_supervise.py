"""`dfactory bench supervise` runs policies with bot supervisors on a private stack."""

from __future__ import annotations

import json
import subprocess
import sys

KEYS = (
    "takeover_p50_ms",
    "takeover_p99_ms",
    "alert_latency_p50_ms",
    "inference_ms_per_batch",
    "runner_cpu_cores",
    "episodes_lost",
    "errors",
    "machine_probe_us",
)


def test_bench_supervise_answers_the_stalled_robots_alerts_and_reports_them() -> None:
    result = subprocess.run(
        [
            *(sys.executable, "-m", "cli", "bench", "supervise"),
            *("--robots", "2", "--seconds", "14", "--supervisors", "1", "--stalling", "0.5"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(KEYS) <= set(report), report
    assert report["errors"] == 0, report["error_samples"]
    assert report["episodes_lost"] == 0
    # The random baseline's robot raised an alert; the bot took it over and corrected it.
    assert report["takeovers"] >= 1 and report["alert_latency_p50_ms"] > 0, report
    assert 0 < report["takeover_p50_ms"] <= report["takeover_p99_ms"]
    assert report["inference_ms_per_batch"] > 0
