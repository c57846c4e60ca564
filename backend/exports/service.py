"""Export rules: resolving an export job's dataset (or the one to build) at submission,
finding its tarball."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend.datasets import service as datasets_service
from backend.datasets.service import get_dataset
from backend.exports.schemas import ExportLeRobotParams
from backend.jobs.models import Job, JobKind, JobStatus
from kit.errors import Conflict, InvalidInput, NotFound

EXPORTS_SUBDIR = "exports"
TARBALL = "lerobot.tar.gz"


def prepare_export_params(db: Session, params: ExportLeRobotParams) -> dict[str, Any]:
    """What the job row stores: the dataset to export (``dataset_id`` and its path), or the
    resolved ``build`` params of the one to build (`prepare_vn_params`), and ``videos``.

    Raises NotFound (no such dataset or task, episode ids that are not usable episodes of
    the task) or InvalidInput (episodes that are not in the dataset, a filter that matches
    no episode).
    """
    videos = (
        {"cameras": list(params.cameras), "width": params.width, "height": params.height}
        if params.with_videos
        else None
    )
    if params.dataset_id is None:
        build = datasets_service.prepare_vn_params(db, params.build_params())
        return {"dataset_id": None, "task": build["task"], "build": build, "videos": videos}
    dataset = get_dataset(db, params.dataset_id)
    if params.episode_ids is not None:
        present = {str(e["episode_id"]) for e in dataset.manifest.get("episodes", [])}
        missing = [e for e in params.episode_ids if e not in present]
        if missing:
            raise InvalidInput(
                f"{len(missing)} of the episodes are not in dataset {dataset.id}",
                detail={"missing": missing[:20], "expected": "episode ids of the dataset"},
            )
    return {
        "dataset_id": dataset.id,
        "dataset_path": dataset.path,
        "task": dataset.manifest.get("task", params.task),
        "episode_ids": params.episode_ids,
        "videos": videos,
    }


def export_tarball(db: Session, storage_dir: Path, job_id: str) -> Path:
    """The tarball of export job ``job_id``. Raises NotFound (no such export job) or
    Conflict (409, the job has not succeeded)."""
    job = db.get(Job, job_id)
    if job is None or job.kind != JobKind.export_lerobot:
        raise NotFound(f"no export job with id {job_id!r}")
    if job.status != JobStatus.succeeded or not job.result:
        raise Conflict(
            f"export {job_id} is {job.status}; it can be downloaded once it has succeeded",
            detail={"status": job.status, "expected": JobStatus.succeeded},
        )
    path = storage_dir / str(job.result["tarball"])
    if not path.is_file():
        raise NotFound(f"the files of export {job_id} are gone")
    return path
