"""``dfactory loadtest --chaos``: the drill schedule, its summary, and one short run with
every drill that must end with an exact ledger match."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from typing import Any

import pytest

from bots.loadtest.chaos import (
    DRILLS,
    LEAD_FRACTION,
    TAIL_FRACTION,
    DrillResult,
    schedule_drills,
    summarize_drills,
)
from bots.loadtest.drills import RECOVERY_TIMEOUT_S


def test_every_drill_runs_once_inside_the_window_apart_from_the_others() -> None:
    drills = schedule_drills(120.0, seed=3)
    assert sorted(d.process for d in drills) == sorted(DRILLS)
    times = sorted(d.at_s for d in drills)
    assert times[0] >= 120.0 * LEAD_FRACTION
    assert times[-1] <= 120.0 * (1.0 - TAIL_FRACTION)
    slot_s = 120.0 * (1.0 - LEAD_FRACTION - TAIL_FRACTION) / len(DRILLS)
    assert all(b - a >= slot_s / 2.0 - 1e-6 for a, b in itertools.pairwise(times))


def test_the_schedule_is_the_seeds() -> None:
    assert schedule_drills(90.0, seed=7) == schedule_drills(90.0, seed=7)
    assert schedule_drills(90.0, seed=7) != schedule_drills(90.0, seed=8)


@pytest.mark.parametrize(
    ("drills", "message"),
    [(["shard", "disk"], "unknown drills"), (["api", "api"], "at most once")],
)
def test_a_bad_drill_list_is_refused(drills: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        schedule_drills(120.0, seed=0, drills=drills)


def test_a_window_too_short_for_the_drills_says_how_long_it_must_be() -> None:
    with pytest.raises(ValueError, match="give at least"):
        schedule_drills(10.0, seed=0)


def test_a_drill_that_did_not_recover_fails_the_summary() -> None:
    results = [DrillResult("api", 10.0, 42, 3.5, 1), DrillResult("worker", 30.0, 43, None, 2)]
    summary = summarize_drills(results)
    assert summary["drills_recovered"] is False
    assert summary["drill_recovery_max_s"] == 3.5
    assert [d["process"] for d in summary["drills"]] == ["api", "worker"]


@pytest.fixture(scope="module")
def chaos_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One short ``dfactory loadtest --chaos`` on a private stack: every drill, once."""
    out = tmp_path_factory.mktemp("chaos")
    command = [sys.executable, "-m", "cli", "loadtest", "--tutors", "2", "--labelers", "1"]
    command += ["--supervisors", "0", "--minutes", "1", "--chaos", "--labeler-speedup", "10"]
    # The grace ends once every episode is stored or ended; a long one costs nothing then
    # and gives a loaded machine room to recover the episodes the drills cut short.
    command += ["--job-interval", "20", "--grace", "45", "--json", "--out", str(out)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    proc = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert proc.stdout.strip(), proc.stderr[-3000:]
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    result["exit_status"] = proc.returncode
    return result


@pytest.mark.slow
def test_nothing_acknowledged_is_lost_through_the_drills(chaos_run: dict[str, Any]) -> None:
    # The counts one by one first, so a failure says which part of the ledger broke.
    counts = {k: v for k, v in chaos_run.items() if k.startswith(("episodes_", "labels_", "jobs_"))}
    counts["drills"] = chaos_run.get("drills")
    assert chaos_run["episodes_recorded"] > 0 and chaos_run["episodes_lost"] == 0, counts
    # Driven without an acknowledgement (the finish died with the API, the shard died under
    # it): ended all the same, `recovered` included, never missing.
    assert chaos_run["episodes_in_flight_missing"] == 0, counts
    assert chaos_run["labels_sent"] > 0 and chaos_run["labels_lost"] == 0, counts
    assert chaos_run["jobs_submitted"] >= 2 and chaos_run["jobs_lost"] == 0, counts
    assert chaos_run["jobs_duplicated"] == 0 and chaos_run["jobs_unfinished"] == 0, counts
    assert chaos_run["jobs_succeeded"] + chaos_run["jobs_failed"] == chaos_run["jobs_submitted"]
    assert chaos_run["ledger_match"] is True, chaos_run
    assert chaos_run["exit_status"] == 0, chaos_run.get("error_samples")


@pytest.mark.slow
@pytest.mark.parametrize("process", DRILLS)
def test_each_drill_killed_its_process_and_the_factory_recovered(
    chaos_run: dict[str, Any], process: str
) -> None:
    drills = {d["process"]: d for d in chaos_run["drills"]}
    assert set(drills) == set(DRILLS)
    drill = drills[process]
    assert drill["pid"] > 0, f"the {process} drill found no process to kill"
    assert drill["restarts"] >= 1
    assert drill["recovery_s"] is not None and drill["recovery_s"] < RECOVERY_TIMEOUT_S
