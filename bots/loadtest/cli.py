"""The ``dfactory loadtest`` command (registered in `cli.main`)."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["loadtest_command"]

SHOWN = (
    "database",
    "api_replicas",
    "shards",
    "ledger_match",
    "episodes_recorded",
    "episodes_lost",
    "episodes_in_flight",
    "labels_sent",
    "labels_lost",
    "interventions_made",
    "interventions_lost",
    "jobs_submitted",
    "jobs_succeeded",
    "jobs_duplicated",
    "errors",
    "episodes_recovered",
    "drill_recovery_max_s",
    "teleop_latency_p99_ms",
    "rest_latency_p99_ms",
)


def loadtest_command(
    tutors: Annotated[int, typer.Option(help="bot tutors recording demonstrations", min=0)] = 100,
    labelers: Annotated[int, typer.Option(help="bot labelers", min=0)] = 20,
    supervisors: Annotated[
        int, typer.Option(help="bot supervisors over robots running a baseline policy", min=0)
    ] = 2,
    minutes: Annotated[float, typer.Option(help="the measured window", min=0.05)] = 10.0,
    robots: Annotated[
        int | None,
        typer.Option(help="robots of the private fleet (default: tutors + 2 per supervisor)"),
    ] = None,
    url: Annotated[
        str | None, typer.Option(help="run against this stack (default: start a private one)")
    ] = None,
    out: Annotated[Path, typer.Option(help="folder for loadtest.json and loadtest.html")] = Path(
        "loadtest-report"
    ),
    job_interval: Annotated[
        float, typer.Option(help="seconds between job rounds (VN dataset + rewards)", min=1.0)
    ] = 60.0,
    labeler_speedup: Annotated[
        float, typer.Option(help="labelers watch this many times faster than a person")
    ] = 1.0,
    seed: Annotated[int, typer.Option(help="seed of the bots")] = 0,
    grace: Annotated[
        float,
        typer.Option(help="seconds the platform may take to register the last episodes", min=0.0),
    ] = 30.0,
    chaos: Annotated[
        bool,
        typer.Option(
            "--chaos",
            help="kill a shard, a recorder, the worker, the API and Redis once each at seeded"
            " times during the window, restart them and report each recovery",
        ),
    ] = False,
    postgres: Annotated[
        bool,
        typer.Option(
            "--postgres",
            help="run the private stack on a throwaway PostgreSQL cluster (default: SQLite)",
        ),
    ] = False,
    api_replicas: Annotated[
        int,
        typer.Option(help="API processes of the private stack, the bots spread over them", min=1),
    ] = 1,
    shards: Annotated[int, typer.Option(help="fleet shards of the private stack", min=1)] = 1,
    json_output: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """Run tutors, labelers, supervisors, REST clients and jobs at once; compare what each
    bot did with what the platform stored, and write an HTML report."""
    from bots.loadtest.report import build_series, write_report
    from bots.loadtest.runner import LoadTestConfig, run_loadtest
    from bots.postgres import PostgresMissingError

    try:
        config = LoadTestConfig(
            tutors=tutors,
            labelers=labelers,
            supervisors=supervisors,
            seconds=minutes * 60.0,
            robots=robots,
            url=url,
            seed=seed,
            job_interval_s=job_interval,
            labeler_speedup=labeler_speedup,
            grace_s=grace,
            chaos=chaos,
            postgres=postgres,
            api_replicas=api_replicas,
            shards=shards,
        )
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    # SIGTERM (a timeout, a CI cancel) unwinds like Ctrl-C, so the private stack is stopped.
    signal.signal(signal.SIGTERM, _exit_on_term)
    try:
        run = run_loadtest(config)
    except PostgresMissingError as exc:
        typer.echo(f"error: --postgres: {exc}", err=True)
        raise typer.Exit(2) from None
    series = build_series(run.ledger, run.times, run.cpu_series, config.seconds)
    report = write_report(out, run.result, series)
    if json_output:
        typer.echo(json.dumps({**run.result, "report": str(report)}))
    else:
        for key in SHOWN:
            typer.echo(f"{key:24} {run.result.get(key)}")
        typer.echo(f"report                   {report}")
    if chaos and not json_output:
        for drill in run.result.get("drills", []):
            typer.echo(
                f"drill {drill['process']:10} at {drill['at_s']:7.1f} s  "
                f"recovered in {drill['recovery_s']} s"
            )
    passed = run.result["ledger_match"] and run.result.get("drills_recovered", True)
    raise typer.Exit(0 if passed else 1)


def _exit_on_term(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)
