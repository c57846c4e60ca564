"""The body of the ``export_lerobot`` job, and the same export for the command line.

`export_dataset` writes a registered dataset in LeRobot's v3.0 layout (`lerobot`) with each
episode's tutor from the registry. The job builds ``lerobot/`` and ``lerobot.tar.gz`` in a
staging folder and publishes it as ``{artifacts_dir}/exports/{job_id}`` in the transaction
that marks the job succeeded, so a download never sees half an export.
"""

from __future__ import annotations

import shutil
import tarfile
from collections.abc import Sequence
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.db import session_scope
from backend.episodes.models import Episode
from backend.exports.service import EXPORTS_SUBDIR, TARBALL
from workers.datasets.publish import make_durable, publish_dir, staging_dir
from workers.datasets.training_view import load_training_frames
from workers.export.lerobot import LeRobotExport, write_lerobot_dataset
from workers.runtime import JobContext, JobInputError, JobOutcome

ROBOT_TYPE = "dfactory_bimanual"
_ID_CHUNK = 500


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


def export_dataset(
    db: Session,
    storage_dir: Path,
    dataset_path: str,
    out_dir: Path,
    episode_ids: Sequence[str] | None = None,
) -> LeRobotExport:
    """Write the dataset at ``storage_dir/dataset_path`` to ``out_dir`` (LeRobot v3.0).

    Raises JobInputError when the dataset's folder is gone or cannot be exported.
    """
    root = storage_dir.resolve()
    folder = (root / dataset_path).resolve()
    if not folder.is_relative_to(root) or not folder.is_dir():
        raise JobInputError(f"the dataset's folder {dataset_path} is gone")
    try:
        ids = load_training_frames(folder).episode_ids
        return write_lerobot_dataset(
            folder,
            out_dir,
            tutor_ids=tutor_ids(db, ids),
            episode_ids=episode_ids,
            robot_type=ROBOT_TYPE,
        )
    except (OSError, ValueError) as exc:
        raise JobInputError(f"dataset {dataset_path} cannot be exported: {exc}") from None


def run_export_job(ctx: JobContext) -> JobOutcome:
    """Export the job's dataset; see the module docstring."""
    params = ctx.params
    root = ctx.settings.artifacts_dir / EXPORTS_SUBDIR
    staging = staging_dir(root, ctx.job_id, ctx.attempt)
    ctx.report(0.0, f"exporting dataset {params['dataset_id']}", force=True)
    try:
        for db in session_scope(ctx.sessions):
            export = export_dataset(
                db,
                ctx.settings.storage_dir,
                str(params["dataset_path"]),
                staging / "lerobot",
                params.get("episode_ids"),
            )
        ctx.report(0.7, "packing the tarball", force=True)
        with tarfile.open(staging / TARBALL, "w:gz", compresslevel=6) as tar:
            tar.add(staging / "lerobot", arcname="lerobot")
        make_durable(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / ctx.job_id
    relative = final.relative_to(ctx.settings.storage_dir)
    result = {
        "dataset_id": params["dataset_id"],
        "format": "lerobot/v3.0",
        "episode_count": export.episode_count,
        "frame_count": export.frame_count,
        "fps": export.fps,
        "path": (relative / "lerobot").as_posix(),
        "tarball": (relative / TARBALL).as_posix(),
        "download": f"/api/exports/{ctx.job_id}/download",
    }
    return JobOutcome(
        result=result,
        publish=lambda _db: publish_dir(staging, final),
        discard=lambda: shutil.rmtree(staging, ignore_errors=True),
    )
