"""``dfactory loadtest`` scaled out on one box: PostgreSQL, two API replicas, two shards."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from bots.postgres import PostgresMissingError, find_pg_tool
from bots.runner import replica_url

DFACTORY = [sys.executable, "-m", "cli", "loadtest"]


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}


def test_bots_take_the_replicas_in_turn() -> None:
    urls = ["http://a", "http://b"]
    assert [replica_url(urls, k) for k in range(5)] == ["http://a", "http://b"] * 2 + ["http://a"]
    assert replica_url("http://only", 7) == "http://only"


def test_missing_postgresql_tools_say_what_to_install() -> None:
    with pytest.raises(PostgresMissingError, match="install the PostgreSQL server"):
        find_pg_tool("pg_no_such_tool")


def test_the_stack_options_are_refused_with_a_running_stack(tmp_path: Path) -> None:
    command = [*DFACTORY, "--url", "http://127.0.0.1:9", "--postgres", "--api-replicas", "2"]
    proc = subprocess.run(
        command, capture_output=True, text=True, timeout=60, env=_env(), cwd=tmp_path
    )
    assert proc.returncode == 2
    assert "leave them out with --url" in proc.stderr


@pytest.fixture(scope="module")
def scaled_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A short run on a throwaway PostgreSQL cluster, two API replicas and two shards."""
    out = tmp_path_factory.mktemp("scaleout")
    command = [*DFACTORY, "--postgres", "--api-replicas", "2", "--shards", "2"]
    command += ["--tutors", "3", "--labelers", "2", "--supervisors", "1", "--minutes", "0.5"]
    # The grace ends once every episode is stored: long costs nothing unless one is missing.
    command += ["--labeler-speedup", "10", "--job-interval", "15", "--grace", "45"]
    command += ["--json", "--out", str(out)]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=240, env=_env())
    assert proc.stdout.strip(), proc.stderr[-3000:]
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    result["exit_status"] = proc.returncode
    result["page"] = (out / "loadtest.html").read_text()
    return result


@pytest.mark.slow
@pytest.mark.postgres
def test_the_scaled_out_stack_loses_nothing(scaled_run: dict[str, Any]) -> None:
    result = scaled_run
    assert result["ledger_match"] is True and result["exit_status"] == 0, result
    assert result["episodes_recorded"] > 0 and result["episodes_lost"] == 0
    assert result["episodes_stored"] == result["episodes_recorded"]
    assert result["labels_sent"] > 0 and result["labels_lost"] == 0
    assert result["jobs_submitted"] >= 2 and result["jobs_succeeded"] == result["jobs_submitted"]
    assert result["jobs_duplicated"] == 0
    assert result["errors"] == 0, result["error_samples"]


@pytest.mark.slow
@pytest.mark.postgres
def test_the_report_says_what_ran(scaled_run: dict[str, Any]) -> None:
    result = scaled_run
    assert (result["database"], result["api_replicas"], result["shards"]) == ("postgresql", 2, 2)
    # Every process of the stack was measured: both replicas, both shards and PostgreSQL.
    assert set(result["cpu_cores"]) >= {"api", "api1", "fleet0", "fleet1", "postgres"}
    assert "PostgreSQL" in result["page"] and "2 API replicas, 2 fleet shards" in result["page"]
