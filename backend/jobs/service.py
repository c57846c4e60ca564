"""Job rules for the API: submit (validated per kind, sent after commit), read, cancel."""

from __future__ import annotations

import uuid
from typing import Any, cast

from pydantic import BaseModel, ValidationError
from sqlalchemy import CursorResult, func, select, update
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.datasets import service as datasets_service
from backend.datasets.schemas import VNJobParams
from backend.db import utcnow
from backend.episodes.schemas import RenderJobParams
from backend.episodes.service import prepare_render_params
from backend.exports.schemas import ExportLeRobotParams
from backend.exports.service import prepare_export_params
from backend.jobs.dispatch import send_after_commit
from backend.jobs.errors import JobNotFound
from backend.jobs.models import Job, JobKind, JobStatus
from backend.policies import training as policies_training
from backend.policies.evaluation import EvaluateJobParams, prepare_evaluate_params
from backend.policies.schemas import TrainJobParams
from backend.rewards import service as rewards_service
from backend.rewards.schemas import RatingRefitParams, RewardJobParams
from kit.errors import Conflict, InvalidInput
from kit.pagination import PageParams

PARAM_SCHEMAS: dict[JobKind, type[BaseModel]] = {
    JobKind.velocity_normalization: VNJobParams,
    JobKind.rewards: RewardJobParams,
    JobKind.rating_refit: RatingRefitParams,
    JobKind.train: TrainJobParams,
    JobKind.evaluate: EvaluateJobParams,
    JobKind.export_lerobot: ExportLeRobotParams,
    JobKind.render: RenderJobParams,
}


def validate_params(kind: JobKind, params: dict[str, Any]) -> BaseModel:
    """Parse ``params`` with the kind's schema.

    Raises InvalidInput (422) listing each bad field as ``params.<field>`` with what it
    expects, in the same shape as request validation errors.
    """
    schema = PARAM_SCHEMAS[kind]
    try:
        return schema.model_validate(params)
    except ValidationError as exc:
        fields = [
            {
                "field": ".".join(["params", *(str(part) for part in err["loc"])]),
                "message": err["msg"],
                "type": err["type"],
            }
            for err in exc.errors()
        ]
        raise InvalidInput(f"invalid params for a {kind.value} job", detail=fields) from None


def prepare_params(db: Session, kind: JobKind, params: dict[str, Any]) -> dict[str, Any]:
    """Validate ``params`` and resolve their inputs; returns what the job row stores."""
    parsed = validate_params(kind, params)
    if kind is JobKind.velocity_normalization:
        assert isinstance(parsed, VNJobParams)
        return datasets_service.prepare_vn_params(db, parsed)
    if kind is JobKind.rewards:
        assert isinstance(parsed, RewardJobParams)
        return rewards_service.prepare_reward_params(db, parsed)
    if kind is JobKind.rating_refit:
        assert isinstance(parsed, RatingRefitParams)
        return rewards_service.prepare_refit_params(db, parsed)
    if kind is JobKind.train:
        assert isinstance(parsed, TrainJobParams)
        return policies_training.prepare_train_params(db, parsed)
    if kind is JobKind.evaluate:
        assert isinstance(parsed, EvaluateJobParams)
        return prepare_evaluate_params(db, parsed)
    if kind is JobKind.export_lerobot:
        assert isinstance(parsed, ExportLeRobotParams)
        return prepare_export_params(db, parsed)
    if kind is JobKind.render:
        assert isinstance(parsed, RenderJobParams)
        return prepare_render_params(db, parsed)
    raise AssertionError(f"no preparation for job kind {kind!r}")  # pragma: no cover


def submit_job(
    db: Session, celery_app: Any, user: User, kind: JobKind, params: dict[str, Any]
) -> Job:
    """Create a queued job and send it to the workers once the session commits.

    Raises InvalidInput or NotFound for parameters the kind refuses; no row is created then.
    """
    now = utcnow()
    job = Job(
        id=str(uuid.uuid4()),
        kind=kind.value,
        status=JobStatus.queued,
        params=prepare_params(db, kind, params),
        created_by_id=user.id,
        created_at=now,
        heartbeat_at=now,
        message="queued",
    )
    db.add(job)
    db.flush()
    send_after_commit(db, celery_app, job)
    return job


def get_job(db: Session, job_id: str) -> Job:
    """Raises JobNotFound when there is no job with that id."""
    job = db.get(Job, job_id)
    if job is None:
        raise JobNotFound(job_id)
    return job


def list_jobs(
    db: Session,
    page: PageParams,
    *,
    kind: JobKind | None = None,
    status: JobStatus | None = None,
) -> tuple[list[Job], int]:
    """Jobs, newest first, optionally of one kind and one status."""
    query = select(Job)
    if kind is not None:
        query = query.where(Job.kind == kind.value)
    if status is not None:
        query = query.where(Job.status == status.value)
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = db.scalars(
        query.order_by(Job.created_at.desc(), Job.id).limit(page.limit).offset(page.offset)
    )
    return list(rows), total


def cancel_job(db: Session, job_id: str, user: User) -> Job:
    """Cancel a queued or running job; a running attempt stops at its next progress report.

    Raises JobNotFound, or Conflict (409) when the job has already ended.
    """
    cancelled = db.execute(
        update(Job)
        .where(Job.id == job_id, Job.status.in_([JobStatus.queued, JobStatus.running]))
        .values(
            status=JobStatus.cancelled,
            finished_at=utcnow(),
            message=f"cancelled by {user.username}"[:255],
        )
        .execution_options(synchronize_session=False)
    )
    job = db.get(Job, job_id, populate_existing=True)
    if job is None:
        raise JobNotFound(job_id)
    if not cast(CursorResult[Any], cancelled).rowcount:
        raise Conflict(
            f"job {job_id} has already {job.status}; only queued or running jobs can be cancelled",
            detail={"status": job.status, "expected": [JobStatus.queued, JobStatus.running]},
        )
    return job
