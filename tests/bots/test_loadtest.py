"""``dfactory loadtest``: the ledger comparison, and a short run on a private stack."""

from __future__ import annotations

import base64
import json
import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from bots.loadtest.ledger import JobRecord, Ledger, PlatformRecord, Request, compare
from bots.loadtest.report import build_series, write_report
from bots.loadtest.stored import PlatformTimes

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _ledger() -> Ledger:
    ledger = Ledger(
        episodes_recorded=["e1", "e2", "e3"],
        labels_sent=Counter({("bot-labeler-000", "mcq"): 2, ("bot-labeler-001", "quality"): 1}),
        interventions_made=[("p1", "resume"), ("p2", "end")],
        jobs_submitted=["j1", "j2"],
        teleop_latency_ms=[10.0, 12.0, 30.0],
    )
    ledger.requests += [Request(1.0, "GET /api/robots", 20.0, True)]
    return ledger


def _platform() -> PlatformRecord:
    """Everything the ledger says, stored once."""
    return PlatformRecord(
        episodes_stored={"e1", "e2", "e3"},
        labels_stored=Counter({("bot-labeler-000", "mcq"): 2, ("bot-labeler-001", "quality"): 1}),
        interventions_stored=[("p2", "end"), ("p1", "resume")],
        jobs={"j1": JobRecord("succeeded", 1, 1), "j2": JobRecord("failed", 1, 0)},
        jobs_listed=["j2", "j1", "older"],
    )


def test_a_ledger_the_platform_kept_whole_matches() -> None:
    result = compare(_ledger(), _platform())
    assert result["ledger_match"] is True
    assert (result["episodes_recorded"], result["episodes_stored"]) == (3, 3)
    assert (result["labels_sent"], result["labels_stored"], result["labels_lost"]) == (3, 3, 0)
    assert (result["interventions_made"], result["interventions_stored"]) == (2, 2)
    assert (result["jobs_submitted"], result["jobs_succeeded"], result["jobs_failed"]) == (2, 1, 1)
    assert result["jobs_duplicated"] == 0 and result["errors"] == 0
    assert result["teleop_latency_p50_ms"] == 12.0


def test_a_lost_episode_is_reported() -> None:
    platform = _platform()
    platform.episodes_stored.discard("e2")
    result = compare(_ledger(), platform)
    assert result["episodes_lost"] == 1 and result["episodes_stored"] == 2
    assert result["ledger_match"] is False


def test_an_episode_in_flight_through_a_fault_may_end_recovered_but_not_go_missing() -> None:
    """Driven, never acknowledged (its ``finish`` died with the API, or the shard died
    under it): the registry must still end it, in any state."""
    ledger = _ledger()
    ledger.episodes_in_flight = ["e4", "e5"]
    platform = _platform()
    platform.episodes_ended = {"e4", "e5"}  # e.g. e4 recovered from its partial file
    result = compare(ledger, platform)
    assert result["episodes_in_flight"] == 2 and result["episodes_lost"] == 0
    assert result["ledger_match"] is True
    platform.episodes_ended = {"e4"}  # e5 still recording, or never registered
    result = compare(ledger, platform)
    assert result["episodes_in_flight_missing"] == 1 and result["episodes_lost"] == 1
    assert result["ledger_match"] is False


def test_a_lost_label_is_reported_per_labeler_and_kind() -> None:
    platform = _platform()
    # As many labels in all, but one labeler's mcq is missing and another's is extra.
    platform.labels_stored[("bot-labeler-000", "mcq")] -= 1
    platform.labels_stored[("bot-labeler-001", "mcq")] += 1
    result = compare(_ledger(), platform)
    assert result["labels_lost"] == 1 and result["labels_unacknowledged"] == 1
    assert result["ledger_match"] is False


def test_an_extra_stored_label_does_not_break_the_match() -> None:
    platform = _platform()
    platform.labels_stored[("bot-labeler-000", "thumbs")] += 1  # its 201 was lost on the way
    result = compare(_ledger(), platform)
    assert result["labels_unacknowledged"] == 1 and result["ledger_match"] is True


def test_a_lost_intervention_is_reported() -> None:
    platform = _platform()
    platform.interventions_stored = [("p1", "resume"), ("p2", "resume")]
    result = compare(_ledger(), platform)
    assert result["interventions_lost"] == 1 and result["ledger_match"] is False


@pytest.mark.parametrize(
    "change",
    [
        pytest.param(lambda p: p.jobs.update(j1=JobRecord("succeeded", 2, 1)), id="run twice"),
        pytest.param(lambda p: p.jobs.update(j1=JobRecord("succeeded", 1, 2)), id="two results"),
        pytest.param(lambda p: p.jobs_listed.append("j1"), id="listed twice"),
    ],
)
def test_a_duplicated_job_is_reported(change: object) -> None:
    platform = _platform()
    change(platform)  # type: ignore[operator]
    result = compare(_ledger(), platform)
    assert result["jobs_duplicated"] == 1 and result["ledger_match"] is False


def test_a_lost_job_is_reported() -> None:
    platform = _platform()
    del platform.jobs["j2"]
    platform.jobs_listed.remove("j2")
    result = compare(_ledger(), platform)
    assert result["jobs_lost"] == 1 and result["ledger_match"] is False


def _embedded_pngs(page: str) -> list[bytes]:
    return [base64.b64decode(b) for b in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


def test_the_report_is_one_self_contained_page(tmp_path: Path) -> None:
    ledger = _ledger()
    ledger.requests.append(Request(7.0, "GET /api/jobs", 0.0, False))
    times = PlatformTimes(episodes_ended_s=[3.0, 9.0, 12.0], labels_made_s=[5.0, 6.0])
    series = build_series(ledger, times, {"api": [(2.0, 0.3), (4.0, 0.5)]}, duration_s=20.0)
    assert series["failed_requests"][series["t_s"].index(5.0)] == 1
    result = compare(ledger, _platform())
    page = write_report(tmp_path, result, series).read_text()
    assert "ledger matches" in page
    pngs = _embedded_pngs(page)
    assert len(pngs) == 4 and all(png.startswith(PNG_MAGIC) for png in pngs)
    assert not re.search(r'(src|href)="(?!data:)', page), "no external asset"
    assert json.loads((tmp_path / "loadtest.json").read_text())["result"]["episodes_lost"] == 0


@pytest.mark.slow
def test_a_short_load_test_loses_nothing(tmp_path: Path) -> None:
    """Tutors, labelers, a supervisor over two baseline robots, REST clients and jobs at
    once on a private stack: everything the bots did is stored, and the report says so."""
    out = tmp_path / "report"
    command = [sys.executable, "-m", "cli", "loadtest", "--tutors", "3"]
    # Half a minute with a job round every 15 s: as the scale-out run, which asserts the same.
    command += ["--labelers", "2", "--supervisors", "1", "--minutes", "0.5", "--json"]
    command += ["--labeler-speedup", "10", "--job-interval", "15", "--out", str(out)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    proc = subprocess.run(command, capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["ledger_match"] is True, result
    assert result["episodes_recorded"] > 0 and result["episodes_lost"] == 0
    assert result["labels_sent"] > 0 and result["labels_stored"] >= result["labels_sent"]
    assert result["jobs_submitted"] >= 2 and result["jobs_succeeded"] > 0
    assert result["jobs_duplicated"] == 0
    assert result["errors"] == 0, result["error_samples"]
    assert set(result["cpu_cores"]) >= {"api", "redis", "fleet0", "worker", "pilot"}
    page = (out / "loadtest.html").read_text()
    pngs = _embedded_pngs(page)
    assert len(pngs) == 4 and all(png.startswith(PNG_MAGIC) for png in pngs)
