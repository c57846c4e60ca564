"""``dfactory render``: an episode's cameras rendered to MP4 with the render job's code.

Against the configured database and storage: the episode's file and trim window come from
the registry. Without ``--out`` the videos replace the episode's rendered videos (what the
API serves and the replay page shows); with ``--out FILE`` one camera is written there.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer


def render_command(
    episode_id: Annotated[str, typer.Argument(help="the episode's id")],
    camera: Annotated[
        list[str] | None,
        typer.Option(help="head_cam, left_wrist_cam or right_wrist_cam; repeatable"),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="write this MP4 file (one camera; default head_cam)")
    ] = None,
    fps: Annotated[int | None, typer.Option(help="video frame rate in Hz")] = None,
    width: Annotated[int | None, typer.Option(help="in px, even")] = None,
    height: Annotated[int | None, typer.Option(help="in px, even")] = None,
) -> None:
    """Render an episode's cameras (its kept span) to MP4 from the recorded states."""
    from backend.db import make_engine, make_session_factory, session_scope
    from backend.episodes.service import RENDERS_SUBDIR
    from backend.jobs.models import JobKind
    from backend.jobs.service import prepare_params
    from backend.preflight import PreflightError, check_database, load_settings
    from kit.errors import DFactoryError
    from workers.render.job import episode_source, publish_files, render_episode, spec_of
    from workers.runtime import JobInputError

    cameras = camera or (["head_cam"] if out is not None else None)
    if out is not None and cameras is not None and len(cameras) != 1:
        typer.echo("error: --out writes one camera; give one --camera", err=True)
        raise typer.Exit(2)
    given: dict[str, Any] = {"episode_id": episode_id, "cameras": cameras}
    given.update(fps=fps, width=width, height=height)
    params = {k: v for k, v in given.items() if v is not None}
    try:
        settings = load_settings()
        check_database(settings)
    except PreflightError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    engine = make_engine(settings.database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            stored = prepare_params(db, JobKind.render, params)
            source = episode_source(db, settings.storage_dir, episode_id)
        spec = spec_of(stored)
        root = settings.artifacts_dir / RENDERS_SUBDIR if out is None else out.parent
        root.mkdir(parents=True, exist_ok=True)
        names = [f"{c}.mp4" for c in spec.cameras]

        def progress(done: int, total: int) -> None:
            typer.echo(f"rendered {done} of {total} frames", err=True)

        with tempfile.TemporaryDirectory(prefix=".render-", dir=root) as work:
            rendered = render_episode(source, spec, Path(work), progress)
            if out is None:
                final = root / episode_id
                publish_files(Path(work), final, names)
                written = [final / n for n in names]
            else:
                Path(work, names[0]).replace(out)
                written = [out]
        span = f" from {rendered.start_s:.2f} s" if rendered.start_s > 0 else ""
        frames = rendered.frames[spec.cameras[0]]
        typer.echo(f"wrote {frames} frames at {spec.fps} fps{span}:")
        for path in written:
            typer.echo(f"  {path}")
    except DFactoryError as exc:
        typer.echo(f"error: {exc.message} {exc.detail or ''}".rstrip(), err=True)
        raise typer.Exit(2) from None
    except JobInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    finally:
        engine.dispose()
