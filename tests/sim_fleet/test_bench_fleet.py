"""`dfactory bench fleet` runs a real shard and prints one JSON object about it."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_fleet_prints_the_shards_timing_and_the_machine_probe() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "backend.cli", "bench", "fleet", "--robots", "3", "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["robots"] == 3 and report["recording"] is True
    assert report["episode_files"] == 3, "every robot's episode is finished into a file"
    assert report["real_time_factor"] > 0.5
    assert sum(report["tick_share"].values()) > 0.99
    assert 0 < report["cpu_cores_recorder"] < report["cpu_cores_used"], "the recorder wrote"
    before, after = report["machine_probe_us"]
    assert 0 < before < 1000 and 0 < after < 1000
    # The ratio that travels between machines: the shard's CPU per robot tick over the bare
    # step; a tick costs at least its own physics.
    assert 0 < report["mujoco_us_per_robot_step"] < report["cpu_us_per_robot_tick"]
    assert report["overhead_vs_bare_physics"] > 1.0
