"""The body of the ``export_lerobot`` job, and the same export for the command line.

`export_from_params` writes a dataset in LeRobot's v3.0 layout (`lerobot`) with each
episode's tutor from the registry: a registered dataset, or one it first builds from the
task's episodes with the VN job's code (`build_dataset`, in a scratch folder that is not
registered and not exported). With ``videos`` it renders each camera from the episodes'
recorded files. The job builds ``lerobot/`` and ``lerobot.tar.gz`` in a staging folder and
publishes it as ``{artifacts_dir}/exports/{job_id}`` in the transaction that marks the job
succeeded, so a download never sees half an export.
"""

from __future__ import annotations

import shutil
import tarfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.config import Settings
from backend.db import session_scope
from backend.episodes.models import Episode
from backend.exports.service import EXPORTS_SUBDIR, TARBALL
from workers.datasets.publish import dataset_id_for, make_durable, publish_dir, staging_dir
from workers.datasets.training_view import load_training_frames
from workers.datasets.vn_dataset import EpisodeSource
from workers.datasets.vn_job import build_dataset, episode_sources
from workers.export.lerobot import DatasetVideos, LeRobotExport, write_lerobot_dataset
from workers.runtime import JobContext, JobInputError, JobOutcome

ROBOT_TYPE = "dfactory_bimanual"
_ID_CHUNK = 500
# Share of the progress bar the dataset build takes, when there is one.
BUILD_SHARE = 0.4
EXPORT_END = 0.7
Progress = Callable[[float, str], None]


def tutor_ids(db: Session, episode_ids: Sequence[str]) -> dict[str, int | None]:
    """Each episode's tutor (None: recorded by a policy or a deleted user)."""
    found: dict[str, int | None] = {}
    ids = list(episode_ids)
    for start in range(0, len(ids), _ID_CHUNK):
        rows = db.execute(
            select(Episode.id, Episode.tutor_id).where(
                Episode.id.in_(ids[start : start + _ID_CHUNK])
            )
        )
        found.update({row[0]: row[1] for row in rows})
    return found


def _dataset_folder(storage_dir: Path, dataset_path: str) -> Path:
    root = storage_dir.resolve()
    folder = (root / dataset_path).resolve()
    if not folder.is_relative_to(root) or not folder.is_dir():
        raise JobInputError(f"the dataset's folder {dataset_path} is gone")
    return folder


def _videos(
    spec: Mapping[str, Any] | None, sources: Sequence[EpisodeSource]
) -> DatasetVideos | None:
    if spec is None:
        return None
    return DatasetVideos(
        cameras=tuple(str(c) for c in spec["cameras"]),
        width=int(spec["width"]),
        height=int(spec["height"]),
        episode_files={s.episode_id: s.path for s in sources},
    )


def export_from_params(
    sessions: sessionmaker[Session],
    settings: Settings,
    params: Mapping[str, Any],
    out_dir: Path,
    work_dir: Path,
    *,
    job_id: str,
    progress: Progress | None = None,
) -> LeRobotExport:
    """Write the export that ``params`` (as `prepare_export_params` stored them) describe to
    ``out_dir`` (LeRobot v3.0); a dataset to build is built in ``work_dir/dataset`` and
    removed after. ``progress(fraction, message)`` runs 0 .. `EXPORT_END`.

    Raises JobInputError when the dataset's folder or an episode's file is gone, or the
    dataset cannot be exported.
    """
    report = progress or (lambda _fraction, _message: None)
    build = params.get("build")
    video_spec = params.get("videos")
    folder = work_dir / "dataset"
    start = 0.0
    try:
        if build is not None:
            folder.mkdir(parents=True)
            built, sources = build_dataset(
                sessions,
                settings.storage_dir,
                build,
                folder,
                dataset_id=dataset_id_for(job_id),
                job_id=job_id,
                progress=lambda f, m: report(BUILD_SHARE * f, m),
            )
            start = BUILD_SHARE
            ids = [str(r["episode_id"]) for r in built.manifest["episodes"]]
            for db in session_scope(sessions):
                tutors = tutor_ids(db, ids)
        else:
            folder = _dataset_folder(settings.storage_dir, str(params["dataset_path"]))
            ids = load_training_frames(folder).episode_ids
            for db in session_scope(sessions):
                tutors = tutor_ids(db, ids)
                sources = episode_sources(db, settings.storage_dir, ids)[0] if video_spec else []

        def video_progress(done: int, total: int) -> None:
            share = (EXPORT_END - start) * done / max(total, 1)
            report(start + share, f"rendered {done} of {total} frames")

        report(start, "writing the LeRobot dataset")
        return write_lerobot_dataset(
            folder,
            out_dir,
            tutor_ids=tutors,
            episode_ids=params.get("episode_ids"),
            robot_type=ROBOT_TYPE,
            videos=_videos(video_spec, sources),
            progress=video_progress,
        )
    except (OSError, ValueError) as exc:
        raise JobInputError(f"the dataset cannot be exported: {exc}") from None
    finally:
        if build is not None:
            shutil.rmtree(work_dir / "dataset", ignore_errors=True)


def run_export_job(ctx: JobContext) -> JobOutcome:
    """Export the job's dataset; see the module docstring."""
    params = ctx.params
    root = ctx.settings.artifacts_dir / EXPORTS_SUBDIR
    staging = staging_dir(root, ctx.job_id, ctx.attempt)
    what = params.get("dataset_id") or f"a new dataset of {params.get('task')}"
    ctx.report(0.0, f"exporting {what}", force=True)
    try:
        export = export_from_params(
            ctx.sessions,
            ctx.settings,
            params,
            staging / "lerobot",
            staging,
            job_id=ctx.job_id,
            progress=ctx.report,
        )
        ctx.report(EXPORT_END, "packing the tarball", force=True)
        with tarfile.open(staging / TARBALL, "w:gz", compresslevel=6) as tar:
            tar.add(staging / "lerobot", arcname="lerobot")
        make_durable(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / ctx.job_id
    relative = final.relative_to(ctx.settings.storage_dir)
    result = {
        "dataset_id": params.get("dataset_id"),
        "task": params.get("task"),
        "format": "lerobot/v3.0",
        "episode_count": export.episode_count,
        "frame_count": export.frame_count,
        "fps": export.fps,
        "videos": sorted(k for k, f in export.features.items() if f["dtype"] == "video"),
        "path": (relative / "lerobot").as_posix(),
        "tarball": (relative / TARBALL).as_posix(),
        "download": f"/api/exports/{ctx.job_id}/download",
    }
    return JobOutcome(
        result=result,
        publish=lambda _db: publish_dir(staging, final),
        discard=lambda: shutil.rmtree(staging, ignore_errors=True),
    )
