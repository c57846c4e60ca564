"""`dfactory bench teleop` drives bots on a private stack of two shards and reports it."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_teleop_on_two_shards_loses_nothing_and_measures_every_session() -> None:
    result = subprocess.run(
        [
            *(sys.executable, "-m", "cli", "bench", "teleop"),
            *("--sessions", "4", "--robots", "6", "--seconds", "4", "--shards", "2"),
            *("--bot-processes", "1"),
        ],
        capture_output=True,
        text=True,
        timeout=240,
        check=True,
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    # Four tutors on a fleet of six: two robots wait for a tutor throughout.
    assert report["sessions"] == 4 and report["shards"] == 2 and report["robots"] == 6
    assert report["errors"] == 0, report["error_samples"]
    assert report["episodes_lost"] == 0
    # Four bots at 30 commands/s each, and a state back for nearly every one.
    assert (
        report["commands_per_s"] > 60
        and report["latency_samples"] > 0.8 * (report["commands_sent"])
    )
    assert 0 < report["latency_p50_ms"] <= report["latency_p99_ms"]
    assert report["fleet_late_p50_ms"] < 10.0, "both shards keep their 100 Hz clock"
    assert 0.9 <= report["fleet_real_time_factor"] <= 1.1


def test_bench_teleop_refuses_fewer_robots_than_sessions() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cli", "bench", "teleop", "--sessions", "4", "--robots", "3"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "--robots 3 for 4 sessions; expected at least one robot per session" in result.stderr
