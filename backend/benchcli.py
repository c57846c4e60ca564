"""``dfactory bench …``: benchmarks that print one JSON object (see docs/benchmarks.md)."""

from __future__ import annotations

import json
from typing import Annotated

import typer

bench_app = typer.Typer(help="Benchmarks; each prints one JSON object.", no_args_is_help=True)


@bench_app.command("fleet")
def bench_fleet(
    robots: Annotated[int, typer.Option(help="robots in the shard")] = 100,
    seconds: Annotated[float, typer.Option(help="measured wall seconds")] = 30.0,
    task: Annotated[str, typer.Option(help="task every robot runs")] = "pick_place",
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """One shard, every robot recording an episode under a scripted command stream."""
    from sim_fleet.bench import run_fleet_benchmark

    typer.echo(json.dumps(run_fleet_benchmark(robots, seconds, task)))
