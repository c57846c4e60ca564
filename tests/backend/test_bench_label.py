"""`dfactory bench label` runs bot labelers on a private stack and reports what it measured."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_label_loses_no_label_and_reports_every_measure() -> None:
    result = subprocess.run(
        [
            *(sys.executable, "-m", "cli", "bench", "label", "--json"),
            *("--labelers", "3", "--seconds", "4", "--episodes", "4", "--tasks", "pick_place"),
            *("--speedup", "50"),
        ],
        capture_output=True,
        text=True,
        timeout=240,
        check=True,
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["labelers"] == 3 and report["episodes"] == 4
    assert report["errors"] == 0, report["error_samples"]
    assert report["labels"] > 0 and report["labels_lost"] == 0
    assert report["labels_stored"] == report["labels"]
    assert report["own_episodes_offered"] == 0
    assert 0 < report["label_submit_p50_ms"] <= report["label_submit_p99_ms"]
    assert 0 < report["replay_open_p50_ms"] <= report["replay_open_p99_ms"]
    assert report["labels_per_s"] > 0 and report["cpu_cores_api"] > 0
    assert len(report["machine_probe_us"]) == 2
