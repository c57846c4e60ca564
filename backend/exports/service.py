"""Export rules: resolving an export job's dataset at submission, finding its tarball."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.datasets.models import Dataset
from backend.datasets.service import get_dataset
from backend.exports.schemas import ExportLeRobotParams
from backend.fleet import service as fleet_service
from backend.jobs.models import Job, JobKind, JobStatus
from backend.kit.errors import Conflict, InvalidInput, NotFound

EXPORTS_SUBDIR = "exports"
TARBALL = "lerobot.tar.gz"


def resolve_dataset(db: Session, dataset_id: str | None, task: str | None) -> Dataset:
    """The dataset ``dataset_id``, else the newest of ``task``. Raises NotFound."""
    if dataset_id is not None:
        return get_dataset(db, dataset_id)
    assert task is not None
    task_row = fleet_service.get_task_by_name(db, task)
    dataset = db.scalar(
        select(Dataset)
        .where(Dataset.task_id == task_row.id)
        .order_by(Dataset.created_at.desc(), Dataset.id)
        .limit(1)
    )
    if dataset is None:
        raise NotFound(
            f"task {task!r} has no dataset yet; build one with a velocity_normalization job"
        )
    return dataset


def prepare_export_params(db: Session, params: ExportLeRobotParams) -> dict[str, Any]:
    """What the job row stores. Raises NotFound (no such dataset or task) or InvalidInput
    (episodes that are not in the dataset)."""
    dataset = resolve_dataset(db, params.dataset_id, params.task)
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
