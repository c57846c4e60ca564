"""`dfactory bench fleet` runs a real shard and prints one JSON object about it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def test_bench_fleet_prints_the_shards_timing_and_the_machine_probe() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cli", "bench", "fleet", "--robots", "3", "--seconds", "1"],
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
    # Split in two: the physics as the ticks ran it (MuJoCo was timed inside them), and the
    # software around it; together they are the whole.
    physics_in_run = report["physics_in_run_us_per_robot_step"]
    assert 0 < physics_in_run < report["cpu_us_per_robot_tick"]
    assert report["non_physics_us_per_robot_tick"] == pytest.approx(
        report["cpu_us_per_robot_tick"] - physics_in_run, abs=0.05
    )
    assert report["physics_in_run_vs_bare"] + report["non_physics_vs_bare_physics"] == (
        pytest.approx(report["overhead_vs_bare_physics"], abs=0.02)
    )


def test_several_shards_run_at_once_and_the_fleet_sums_them() -> None:
    command = ["bench", "fleet", "--robots", "2", "--seconds", "1", "--shards", "2"]
    result = subprocess.run(
        [sys.executable, "-m", "cli", *command],
        capture_output=True,
        text=True,
        timeout=180,
        check=True,
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    shards = report["per_shard"]
    assert report["shards"] == 2 and report["robots"] == 4 and len(shards) == 2
    assert all(s["recording"] and s["episode_files"] == 2 for s in shards)
    assert report["real_time_factor"] == min(s["real_time_factor"] for s in shards)
    assert report["cpu_cores_used"] == round(sum(s["cpu_cores_used"] for s in shards), 3)
    assert report["overhead_vs_bare_physics"] > 1.0
    assert 0 < report["non_physics_us_per_robot_tick"] < report["cpu_us_per_robot_tick"]
