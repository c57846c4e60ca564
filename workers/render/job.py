"""The body of the ``render`` job: an episode's cameras as MP4 videos.

The videos are written in a staging folder under ``{artifacts_dir}/renders`` and moved to
``{artifacts_dir}/renders/{episode_id}/{camera}.mp4`` one file at a time (``os.replace``)
in the transaction that marks the job succeeded, so a viewer sees either the previous video
or the complete new one, and rendering one camera again leaves the others in place.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from sqlalchemy.orm import Session

from backend.episodes.service import RENDERS_SUBDIR, video_url
from sim_fleet.episode_reader import read_episode
from workers.datasets.publish import make_durable, staging_dir
from workers.render.video import VideoSpec, render_videos
from workers.runtime import JobContext, JobInputError, JobOutcome


def _episode_path(storage_dir: Path, file_path: str) -> Path:
    root = storage_dir.resolve()
    path = (root / file_path).resolve()
    if not path.is_relative_to(root) or not path.is_file():
        raise JobInputError(f"the episode's file {file_path} is gone")
    return path


def _publish_files(staging: Path, final: Path, names: list[str]) -> None:
    final.mkdir(parents=True, exist_ok=True)
    for name in names:
        os.replace(staging / name, final / name)
    fd = os.open(final, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    shutil.rmtree(staging, ignore_errors=True)


def run_render_job(ctx: JobContext) -> JobOutcome:
    """Render the job's episode; see the module docstring."""
    params = ctx.params
    episode_id = str(params["episode_id"])
    spec = VideoSpec(
        cameras=tuple(params["cameras"]),
        fps=int(params["fps"]),
        width=int(params["width"]),
        height=int(params["height"]),
    )
    ctx.report(0.0, f"reading episode {episode_id}", force=True)
    try:
        episode = read_episode(_episode_path(ctx.settings.storage_dir, str(params["file_path"])))
    except ValueError as exc:
        raise JobInputError(f"episode {episode_id} cannot be read: {exc}") from None

    def progress(done: int, total: int) -> None:
        ctx.report(done / total, f"rendered {done} of {total} frames", force=done == total)

    root = ctx.settings.artifacts_dir / RENDERS_SUBDIR
    staging = staging_dir(root, ctx.job_id, ctx.attempt)
    try:
        frames = render_videos(episode, spec, staging, progress)
        make_durable(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    names = [f"{camera}.mp4" for camera in spec.cameras]
    final = root / episode_id

    def publish(_db: Session) -> None:
        _publish_files(staging, final, names)

    result = {
        "episode_id": episode_id,
        "fps": spec.fps,
        "width": spec.width,
        "height": spec.height,
        "frame_count": frames[spec.cameras[0]],
        "videos": {camera: video_url(episode_id, camera) for camera in spec.cameras},
    }
    return JobOutcome(
        result=result,
        publish=publish,
        discard=lambda: shutil.rmtree(staging, ignore_errors=True),
    )
