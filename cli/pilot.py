"""``dfactory pilot``: a policy runner driving deployed robots (`sim_fleet.pilot.runner`)."""

from __future__ import annotations

from typing import Annotated

import typer

from backend.preflight import PreflightError, check_redis, load_settings


def pilot_command(
    robots: Annotated[
        int, typer.Option(min=1, max=1000, help="most robots this runner drives")
    ] = 64,
    hz: Annotated[
        float | None,
        typer.Option(min=1.0, max=1000.0, help="command rate [Hz] (default: the fleet's)"),
    ] = None,
    device: Annotated[str, typer.Option(help="inference device: cpu, cuda or auto")] = "cpu",
    threads: Annotated[int, typer.Option(min=1, max=64, help="torch threads for inference")] = 1,
) -> None:
    """Run a policy runner: claim deployed robots (leases in Redis), batch their inference
    and send their commands until Ctrl-C or SIGTERM."""
    try:
        settings = load_settings()
        check_redis(settings.require_redis_url())
    except PreflightError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    import torch

    from sim_fleet.collector import freeze_long_lived
    from sim_fleet.pilot.runner import run_pilot

    torch.set_num_threads(threads)
    freeze_long_lived()
    raise typer.Exit(run_pilot(settings, capacity=robots, command_hz=hz, device=device))
