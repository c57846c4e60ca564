"""``dfactory export``: write a built dataset in another tool's layout, from the shell."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

export_app = typer.Typer(help="Export datasets (LeRobot v3).", no_args_is_help=True)


@export_app.command("lerobot")
def export_lerobot(
    out: Annotated[Path, typer.Option("--out", help="folder to write (must not exist)")],
    task: Annotated[str | None, typer.Option(help="export the newest dataset of this task")] = None,
    dataset: Annotated[
        str | None, typer.Option(help="dataset id (default: newest of --task)")
    ] = None,
) -> None:
    """Write a dataset in LeRobot's v3.0 layout, with the export job's code, against the
    configured database and storage."""
    from backend.db import make_engine, make_session_factory, session_scope
    from backend.exports.service import resolve_dataset
    from backend.kit.errors import DFactoryError
    from backend.preflight import PreflightError, check_database, load_settings
    from workers.export.job import export_dataset
    from workers.runtime import JobInputError

    if task is None and dataset is None:
        typer.echo("error: give --task or --dataset", err=True)
        raise typer.Exit(2)
    try:
        settings = load_settings()
        check_database(settings)
    except PreflightError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    engine = make_engine(settings.database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            row = resolve_dataset(db, dataset, task)
            export = export_dataset(db, settings.storage_dir, row.path, out)
        typer.echo(
            f"wrote {export.frame_count} frames of {export.episode_count} episodes "
            f"at {export.fps} fps to {out}"
        )
    except DFactoryError as exc:
        typer.echo(f"error: {exc.message} {exc.detail or ''}".rstrip(), err=True)
        raise typer.Exit(2) from None
    except (JobInputError, FileExistsError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    finally:
        engine.dispose()
