"""`dfactory bench replay` records an episode, opens its replay from many clients, reports."""

from __future__ import annotations

import json
import os
import subprocess
import sys


def test_bench_replay_opens_the_recorded_episode_from_every_viewer() -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli",
            "bench",
            "replay",
            "--viewers",
            "3",
            "--opens",
            "2",
            "--seconds",
            "2",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        check=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["errors"] == 0, report["error_samples"]
    assert report["opens"] == 6 and report["frame_count"] == 100
    assert 0 < report["payload_bytes"] < report["payload_raw_bytes"]
    assert 0 < report["replay_open_p50_ms"] <= report["replay_open_p99_ms"]
    assert report["cpu_s_per_open"] > 0
    before, after = report["machine_probe_us"]
    assert before > 0 and after > 0
