"""`dfactory bench takeover` takes policy robots over on a private stack and reports it."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_takeover_times_every_takeover_without_errors() -> None:
    result = subprocess.run(
        [
            *(sys.executable, "-m", "cli", "bench", "takeover"),
            *("--robots", "2", "--takeovers", "4"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["errors"] == 0, report["error_samples"]
    assert report["takeovers"] == 4
    assert 0 < report["takeover_p50_ms"] <= report["takeover_p99_ms"]
