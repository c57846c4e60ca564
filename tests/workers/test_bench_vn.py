"""`dfactory bench vn` prints one JSON object with both throughputs."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_vn_prints_json() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cli", "bench", "vn", "--episodes", "3", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    report = json.loads(result.stdout)
    assert report["episodes"] == 3
    assert report["pure_x_realtime"] > 0 and report["job_x_realtime"] > 0
    assert report["job"]["frames_out"] > 0
