"""The body of the ``velocity_normalization`` job: episodes from the database, a dataset out.

It re-fetches the episode rows the job was submitted with, builds the dataset in a staging
folder (`build_vn_dataset`), and hands `run_job` a publish step that renames the folder into
``{artifacts_dir}/datasets/{dataset_id}`` and registers its ``dataset`` row in the same
transaction that marks the job succeeded.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.datasets import service as datasets_service
from backend.db import session_scope
from backend.episodes.models import Episode
from workers.datasets.publish import dataset_id_for, make_durable, publish_dir, staging_dir
from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
from workers.runtime import JobContext, JobInputError, JobOutcome
from workers.vn import VNParams

DATASETS_SUBDIR = "datasets"
_ID_CHUNK = 500


def episode_sources(
    db: Session, storage_dir: Path, episode_ids: list[str]
) -> tuple[list[EpisodeSource], list[dict[str, str]]]:
    """Files and trim windows of the episodes, in the given order, and those that have gone
    (with why). ``Episode.file_path`` is relative to the storage dir; one that leads outside
    it is refused.
    """
    root = storage_dir.resolve()
    found: dict[str, tuple[str | None, float | None, float | None]] = {}
    for start in range(0, len(episode_ids), _ID_CHUNK):
        rows = db.execute(
            select(Episode.id, Episode.file_path, Episode.trim_start_s, Episode.trim_end_s).where(
                Episode.id.in_(episode_ids[start : start + _ID_CHUNK]),
                Episode.deleted_at.is_(None),
            )
        )
        found.update({row[0]: (row[1], row[2], row[3]) for row in rows})
    sources, gone = [], []
    for episode_id in episode_ids:
        relative, start_s, end_s = found.get(episode_id, (None, None, None))
        if relative is None:
            gone.append({"episode_id": episode_id, "reason": "episode deleted or has no file"})
            continue
        path = (root / relative).resolve()
        if not path.is_relative_to(root):
            gone.append({"episode_id": episode_id, "reason": "file path outside the storage"})
            continue
        sources.append(EpisodeSource(episode_id, path, start_s, end_s))
    return sources, gone


def run_vn_job(ctx: JobContext) -> JobOutcome:
    """Build the job's dataset; see the module docstring. Raises what the build raises."""
    params = ctx.params
    vn_params = VNParams.from_dict(params["vn"])
    for db in session_scope(ctx.sessions):
        sources, gone = episode_sources(db, ctx.settings.storage_dir, list(params["episode_ids"]))
    if not sources:
        raise JobInputError(f"all {len(gone)} episodes of the job are gone: {gone[:3]}")
    ctx.report(0.0, f"reading {len(sources)} episodes", force=True)

    dataset_id = dataset_id_for(ctx.job_id)
    root = ctx.settings.artifacts_dir / DATASETS_SUBDIR
    staging = staging_dir(root, dataset_id, ctx.attempt)
    try:
        build = build_vn_dataset(
            sources,
            vn_params,
            staging,
            name=params["name"],
            task=params["task"],
            dataset_id=dataset_id,
            job_id=ctx.job_id,
            progress=ctx.report,
            skipped=gone,
        )
        # Before the final transaction, so the job row is locked only for the rename.
        make_durable(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / dataset_id
    relative = final.relative_to(ctx.settings.storage_dir).as_posix()

    def publish(db: Session) -> None:
        publish_dir(staging, final)
        datasets_service.register_dataset(
            db,
            dataset_id=dataset_id,
            job_id=ctx.job_id,
            name=params["name"],
            task_id=int(params["task_id"]),
            episode_count=build.episode_count,
            frame_count=build.frame_count,
            path=relative,
            manifest=build.manifest,
        )

    result = {**build.result, "path": relative}
    return JobOutcome(
        result=result,
        publish=publish,
        discard=lambda: shutil.rmtree(staging, ignore_errors=True),
    )
