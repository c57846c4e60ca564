"""Sending job messages to the workers, only once the row that describes the job is committed.

A handler never sends directly: ``send_after_commit`` registers the send with the request's
session (`backend.dependencies.on_commit`), so a worker never sees a job id whose row does
not exist yet, and a rolled-back request sends nothing. A send that fails after the commit
is logged; the job stays queued and the reconciler sends it again.

Every message for a job carries the job id as its Celery task id and its only argument.
"""

from __future__ import annotations

import logging
from typing import Any

from sqlalchemy.orm import Session

from backend.dependencies import on_commit
from backend.jobs.models import Job, JobKind

log = logging.getLogger(__name__)

# The Celery task that runs each kind, by name, so the API never imports worker code.
TASK_NAMES: dict[JobKind, str] = {
    JobKind.velocity_normalization: "dfactory.jobs.velocity_normalization",
    JobKind.rewards: "dfactory.jobs.rewards",
    JobKind.rating_refit: "dfactory.jobs.rating_refit",
    JobKind.train: "dfactory.jobs.train",
    JobKind.evaluate: "dfactory.jobs.evaluate",
    JobKind.export_lerobot: "dfactory.jobs.export_lerobot",
    JobKind.render: "dfactory.jobs.render",
}
JOB_QUEUE = "dfactory"


def send_job(celery_app: Any, job_id: str, kind: str, *, countdown_s: float | None = None) -> None:
    """Send one message that asks a worker to run job ``job_id`` of ``kind`` now (or
    ``countdown_s`` [s] from now)."""
    celery_app.send_task(
        TASK_NAMES[JobKind(kind)],
        args=[job_id],
        task_id=job_id,
        queue=JOB_QUEUE,
        countdown=countdown_s,
    )


def send_after_commit(db: Session, celery_app: Any, job: Job) -> None:
    """Send ``job``'s message once the request's session commits; never if it rolls back."""
    job_id, kind = job.id, job.kind

    def send() -> None:
        try:
            send_job(celery_app, job_id, kind)
        except Exception:
            # The row is committed as queued; the reconciler re-sends stale queued jobs.
            log.warning("could not send job %s; the reconciler will", job_id, exc_info=True)

    on_commit(db, send)
