"""The body of the ``render`` job: an episode's cameras as MP4 videos.

The episode's file and trim window are read from the registry when the job runs, so the
videos show the span the episode keeps now (video time 0 is its first kept frame). The
videos are written in a staging folder under ``{artifacts_dir}/renders`` and moved to
``{artifacts_dir}/renders/{episode_id}/{camera}.mp4`` one file at a time (``os.replace``)
in the transaction that marks the job succeeded, so a viewer sees either the previous video
or the complete new one, and rendering one camera again leaves the others in place.
`render_episode` is the same rendering for ``dfactory render``.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.orm import Session

from backend.db import session_scope
from backend.episodes.models import Episode
from backend.episodes.service import RENDERS_SUBDIR, video_url
from sim_fleet.episode_reader import read_episode
from workers.datasets.publish import make_durable, staging_dir
from workers.datasets.vn_dataset import EpisodeSource
from workers.render.video import ProgressFn, VideoSpec, render_videos
from workers.runtime import JobContext, JobInputError, JobOutcome


@dataclass(frozen=True)
class RenderedEpisode:
    """What `render_episode` wrote: video frames per camera and the episode time [s] of
    video time 0 (the first kept frame)."""

    frames: dict[str, int]
    start_s: float
    trim: tuple[float | None, float | None]


def _episode_path(storage_dir: Path, file_path: str) -> Path:
    root = storage_dir.resolve()
    path = (root / file_path).resolve()
    if not path.is_relative_to(root) or not path.is_file():
        raise JobInputError(f"the episode's file {file_path} is gone")
    return path


def episode_source(db: Session, storage_dir: Path, episode_id: str) -> EpisodeSource:
    """The episode's file and its trim window, from the registry.

    Raises JobInputError when the episode is gone or has no file.
    """
    row = db.get(Episode, episode_id)
    if row is None or row.deleted_at is not None or not row.file_path:
        raise JobInputError(f"episode {episode_id} is gone or has no file")
    path = _episode_path(storage_dir, row.file_path)
    return EpisodeSource(episode_id, path, row.trim_start_s, row.trim_end_s)


def render_episode(
    source: EpisodeSource,
    spec: VideoSpec,
    out_dir: Path,
    progress: ProgressFn | None = None,
) -> RenderedEpisode:
    """Render the kept span of ``source`` into ``out_dir/{camera}.mp4``.

    Raises JobInputError when the episode cannot be read or rendered (no frames in its trim
    window, joints the model lacks).
    """
    try:
        episode = read_episode(source.path)
        window = source.window(episode.t_s)
        frames = render_videos(episode, spec, out_dir, progress, window)
    except ValueError as exc:
        raise JobInputError(f"episode {source.episode_id} cannot be rendered: {exc}") from None
    return RenderedEpisode(frames, float(episode.t_s[window.start]), (source.start_s, source.end_s))


def publish_files(staging: Path, final: Path, names: list[str]) -> None:
    """Move ``names`` from ``staging`` into ``final`` one by one (each replaces the old file
    at once), then remove ``staging``."""
    final.mkdir(parents=True, exist_ok=True)
    for name in names:
        os.replace(staging / name, final / name)
    fd = os.open(final, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    shutil.rmtree(staging, ignore_errors=True)


def spec_of(params: dict[str, object]) -> VideoSpec:
    """The job params' `VideoSpec` (cameras, fps, width, height)."""
    cameras = params["cameras"]
    assert isinstance(cameras, list)
    return VideoSpec(
        cameras=tuple(str(c) for c in cameras),
        fps=int(str(params["fps"])),
        width=int(str(params["width"])),
        height=int(str(params["height"])),
    )


def run_render_job(ctx: JobContext) -> JobOutcome:
    """Render the job's episode; see the module docstring."""
    episode_id = str(ctx.params["episode_id"])
    spec = spec_of(ctx.params)
    ctx.report(0.0, f"reading episode {episode_id}", force=True)

    def progress(done: int, total: int) -> None:
        ctx.report(done / total, f"rendered {done} of {total} frames", force=done == total)

    root = ctx.settings.artifacts_dir / RENDERS_SUBDIR
    staging = staging_dir(root, ctx.job_id, ctx.attempt)
    try:
        for db in session_scope(ctx.sessions):
            source = episode_source(db, ctx.settings.storage_dir, episode_id)
        rendered = render_episode(source, spec, staging, progress)
        make_durable(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    names = [f"{camera}.mp4" for camera in spec.cameras]
    final = root / episode_id

    def publish(_db: Session) -> None:
        publish_files(staging, final, names)

    result = {
        "episode_id": episode_id,
        "fps": spec.fps,
        "width": spec.width,
        "height": spec.height,
        "frame_count": rendered.frames[spec.cameras[0]],
        "start_s": rendered.start_s,
        "trim": {"start_s": rendered.trim[0], "end_s": rendered.trim[1]},
        "videos": {camera: video_url(episode_id, camera) for camera in spec.cameras},
    }
    return JobOutcome(
        result=result,
        publish=publish,
        discard=lambda: shutil.rmtree(staging, ignore_errors=True),
    )
