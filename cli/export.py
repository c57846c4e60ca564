"""``dfactory export``: write a dataset in another tool's layout, from the shell.

``dfactory export lerobot`` runs the ``export_lerobot`` job's code against the configured
database and storage: a registered dataset (``--dataset``), or one built from ``--task``'s
episodes that match the filter, at the VN or the raw rate, with or without videos. The
parameters are checked as the API checks a job's, so a filter that matches nothing is
refused before anything is written.
"""

from __future__ import annotations

import datetime as dt
import json
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer

export_app = typer.Typer(help="Export datasets (LeRobot v3).", no_args_is_help=True)


def _params(**given: Any) -> dict[str, Any]:
    """The export job's params, leaving out options not given."""
    return {k: v for k, v in given.items() if v not in (None, [], False)}


@export_app.command("lerobot")
def export_lerobot(
    out: Annotated[Path, typer.Option("--out", help="folder to write (must not exist)")],
    task: Annotated[
        str | None, typer.Option(help="build a dataset of this task's episodes and export it")
    ] = None,
    dataset: Annotated[
        str | None, typer.Option(help="export this registered dataset instead (id)")
    ] = None,
    episode: Annotated[
        list[str] | None, typer.Option(help="only this episode id; repeatable")
    ] = None,
    tutor_id: Annotated[int | None, typer.Option(help="only this tutor's episodes")] = None,
    robot_id: Annotated[str | None, typer.Option(help="only this robot's episodes")] = None,
    outcome: Annotated[str | None, typer.Option(help="only this outcome, e.g. success")] = None,
    started_after: Annotated[
        dt.datetime | None, typer.Option(help="episodes started after (ISO 8601, UTC)")
    ] = None,
    started_before: Annotated[
        dt.datetime | None, typer.Option(help="episodes started before (ISO 8601, UTC)")
    ] = None,
    limit: Annotated[int | None, typer.Option(help="the first N episodes by start")] = None,
    mode: Annotated[
        list[str] | None,
        typer.Option(help="episode mode teleop|supervised|policy; repeatable"),
    ] = None,
    rate: Annotated[
        str | None, typer.Option(help="vn (velocity-normalized, default) or raw")
    ] = None,
    rate_hz: Annotated[float | None, typer.Option(help="dataset rate in Hz")] = None,
    with_videos: Annotated[
        bool, typer.Option("--with-videos", help="render the cameras into videos/")
    ] = False,
    camera: Annotated[
        list[str] | None, typer.Option(help="camera to render (default all); repeatable")
    ] = None,
    width: Annotated[int | None, typer.Option(help="video width in px, even")] = None,
    height: Annotated[int | None, typer.Option(help="video height in px, even")] = None,
) -> None:
    """Write a dataset in LeRobot's v3.0 layout, with the export job's code, against the
    configured database and storage."""

    from backend.db import make_engine, make_session_factory, session_scope
    from backend.jobs.models import JobKind
    from backend.jobs.service import prepare_params
    from backend.preflight import PreflightError, check_database, load_settings
    from kit.errors import DFactoryError
    from workers.export.job import export_from_params
    from workers.runtime import JobInputError

    params = _params(
        dataset_id=dataset,
        task=task,
        episode_ids=episode,
        tutor_id=tutor_id,
        robot_id=robot_id,
        outcome=outcome,
        started_after=started_after.isoformat() if started_after else None,
        started_before=started_before.isoformat() if started_before else None,
        limit=limit,
        modes=mode,
        rate=rate,
        vn={"rate_hz": rate_hz} if rate_hz is not None else None,
        with_videos=with_videos,
        cameras=camera,
        width=width,
        height=height,
    )
    if out.exists():
        typer.echo(f"error: {out} exists; give a new folder", err=True)
        raise typer.Exit(2)
    try:
        settings = load_settings()
        check_database(settings)
    except PreflightError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    engine = make_engine(settings.database_url)
    sessions = make_session_factory(engine)
    try:
        for db in session_scope(sessions):
            stored = prepare_params(db, JobKind.export_lerobot, params)
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=".export-", dir=out.parent) as work:
            export = export_from_params(
                sessions,
                settings,
                stored,
                out,
                Path(work),
                job_id=f"cli-{dt.datetime.now(dt.UTC):%Y%m%dT%H%M%S%f}",
                progress=lambda fraction, message: typer.echo(
                    f"{100 * fraction:5.1f}% {message}", err=True
                ),
            )
        videos = [k for k, f in export.features.items() if f["dtype"] == "video"]
        typer.echo(
            f"wrote {export.frame_count} frames of {export.episode_count} episodes "
            f"at {export.fps} fps{f' with {len(videos)} videos' if videos else ''} to {out}"
        )
    except DFactoryError as exc:
        detail = exc.detail if isinstance(exc.detail, (dict, list)) else None
        shown = f" {json.dumps(detail, default=str)}" if detail else ""
        typer.echo(f"error: {exc.message}{shown}", err=True)
        raise typer.Exit(2) from None
    except JobInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    finally:
        engine.dispose()
