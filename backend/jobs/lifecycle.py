"""The job state machine as the workers drive it: claim, heartbeat, finish, reconcile.

Every transition is one conditional ``UPDATE`` (compare and set on status, attempt number
or heartbeat age), so two workers, or a worker and a reconciler, can never both win the same
transition. The attempt number is the ownership token: an attempt that finds it changed has
been superseded and stops.

Lease rule: a running job whose ``heartbeat_at`` is fresher than ``stale_after_s`` belongs to
a live attempt. A duplicate message for it is dropped; once the heartbeat is stale, the
reconciler puts the job back to queued and sends it again. A queued job whose message may
have been lost (sent longer than ``stale_after_s`` ago) is sent again, then again after
doubling intervals, so a long queue does not fill up with duplicates.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import CursorResult, and_, or_, select, update
from sqlalchemy.orm import Session

from backend.jobs.errors import JobCancelled, JobNotFound, JobStopped, JobSuperseded
from backend.jobs.models import Job, JobStatus

# An attempt that dies this many times (killed, out of memory) fails the job for good.
MAX_ATTEMPTS = 3


@dataclass(frozen=True)
class Claim:
    """A started attempt: its number (the ownership token), the job's kind and params."""

    job_id: str
    kind: str
    attempt: int
    params: dict[str, Any]


def _rows(db: Session, statement: Any) -> int:
    result = cast(CursorResult[Any], db.execute(statement))
    return int(result.rowcount)


def _reload(db: Session, job_id: str) -> Job:
    job = db.get(Job, job_id, populate_existing=True)
    if job is None:
        raise JobNotFound(job_id)
    return job


def claim(db: Session, job_id: str, *, now: dt.datetime, stale_after_s: float) -> Claim | None:
    """Start a new attempt of a queued job, or take over one whose attempt went stale.

    Returns None when the job must not run now: it has ended (succeeded, failed, cancelled),
    a live attempt holds it, or it ran out of attempts (it is then marked failed).
    Raises JobNotFound when there is no such job.
    """
    _reload(db, job_id)
    cutoff = now - dt.timedelta(seconds=stale_after_s)
    claimable = or_(
        Job.status == JobStatus.queued,
        and_(Job.status == JobStatus.running, Job.heartbeat_at < cutoff),
    )
    won = _rows(
        db,
        update(Job)
        .where(Job.id == job_id, claimable, Job.attempts < MAX_ATTEMPTS)
        .values(
            status=JobStatus.running,
            attempts=Job.attempts + 1,
            started_at=now,
            heartbeat_at=now,
            progress=0.0,
            message="started",
        )
        .execution_options(synchronize_session=False),
    )
    job = _reload(db, job_id)
    if won:
        return Claim(job_id=job.id, kind=job.kind, attempt=job.attempts, params=dict(job.params))
    if job.attempts >= MAX_ATTEMPTS:
        _give_up(db, job_id, now=now, cutoff=cutoff)
    return None


def _give_up(db: Session, job_id: str, *, now: dt.datetime, cutoff: dt.datetime) -> None:
    _rows(
        db,
        update(Job)
        .where(
            Job.id == job_id,
            or_(
                Job.status == JobStatus.queued,
                and_(Job.status == JobStatus.running, Job.heartbeat_at < cutoff),
            ),
        )
        .values(
            status=JobStatus.failed,
            finished_at=now,
            error=f"its worker stopped in each of {MAX_ATTEMPTS} attempts "
            "(killed, out of memory or lost); not retried again",
        )
        .execution_options(synchronize_session=False),
    )


def _stopped(db: Session, job_id: str, attempt: int) -> JobStopped:
    job = _reload(db, job_id)
    if job.status == JobStatus.cancelled:
        return JobCancelled(f"job {job_id} was cancelled")
    return JobSuperseded(
        f"attempt {attempt} of job {job_id} no longer owns it "
        f"(status {job.status}, attempt {job.attempts})"
    )


def beat(
    db: Session,
    job_id: str,
    attempt: int,
    *,
    progress: float,
    message: str,
    now: dt.datetime,
    result: dict[str, Any] | None = None,
) -> None:
    """Record progress (0-1) and a message, and renew the attempt's lease. ``result``, when
    given, replaces the job's result while it runs (partial results a page can show: a
    train job's loss curve); the final one replaces it again.

    Raises JobCancelled when the job was cancelled, JobSuperseded when another attempt owns it.
    """
    values: dict[str, Any] = {
        "progress": min(max(progress, 0.0), 1.0),
        "message": message[:255],
        "heartbeat_at": now,
    }
    if result is not None:
        values["result"] = result
    owned = _rows(
        db,
        update(Job)
        .where(Job.id == job_id, Job.status == JobStatus.running, Job.attempts == attempt)
        .values(**values)
        .execution_options(synchronize_session=False),
    )
    if not owned:
        raise _stopped(db, job_id, attempt)


def finish(
    db: Session,
    job_id: str,
    attempt: int,
    *,
    status: JobStatus,
    now: dt.datetime,
    result: dict[str, Any] | None = None,
    error: str | None = None,
) -> None:
    """End the attempt as succeeded or failed. Until the caller commits, the row stays locked.

    Raises JobCancelled or JobSuperseded when this attempt no longer owns the job.
    """
    if status not in (JobStatus.succeeded, JobStatus.failed):
        raise ValueError(f"an attempt ends as succeeded or failed, not {status!r}")
    values: dict[str, Any] = {
        "status": status,
        "finished_at": now,
        "heartbeat_at": now,
        "result": result,
        "error": error,
        "message": "done" if status == JobStatus.succeeded else "failed",
    }
    if status == JobStatus.succeeded:
        values["progress"] = 1.0
    owned = _rows(
        db,
        update(Job)
        .where(Job.id == job_id, Job.status == JobStatus.running, Job.attempts == attempt)
        .values(**values)
        .execution_options(synchronize_session=False),
    )
    if not owned:
        raise _stopped(db, job_id, attempt)


def requeue_stale(db: Session, *, now: dt.datetime, stale_after_s: float) -> list[tuple[str, str]]:
    """Put stale running jobs back to queued and pick the queued jobs to send again.

    Returns (job id, kind) of every job whose message the caller must send after committing.
    A stale running job that has used up its attempts is marked failed instead.
    """
    cutoff = now - dt.timedelta(seconds=stale_after_s)
    to_send: list[tuple[str, str]] = []
    stale_running = db.execute(
        select(Job.id, Job.kind, Job.attempts).where(
            Job.status == JobStatus.running, Job.heartbeat_at < cutoff
        )
    ).all()
    for job_id, kind, attempts in stale_running:
        if attempts >= MAX_ATTEMPTS:
            _give_up(db, job_id, now=now, cutoff=cutoff)
            continue
        requeued = _rows(
            db,
            update(Job)
            .where(Job.id == job_id, Job.status == JobStatus.running, Job.heartbeat_at < cutoff)
            .values(
                status=JobStatus.queued,
                heartbeat_at=now,
                message=f"re-queued: attempt {attempts} stopped beating",
            )
            .execution_options(synchronize_session=False),
        )
        if requeued:
            to_send.append((job_id, kind))
    stale_queued = db.execute(
        select(Job.id, Job.kind, Job.created_at, Job.heartbeat_at).where(
            Job.status == JobStatus.queued, Job.heartbeat_at < cutoff
        )
    ).all()
    for job_id, kind, created_at, sent_at in stale_queued:
        # Doubling intervals: sent again at T, 2T, 4T, ... after the first send.
        waited = sent_at - created_at if sent_at is not None else dt.timedelta(0)
        if sent_at is not None and now - sent_at < max(dt.timedelta(seconds=stale_after_s), waited):
            continue
        resent = _rows(
            db,
            update(Job)
            .where(Job.id == job_id, Job.status == JobStatus.queued, Job.heartbeat_at < cutoff)
            .values(heartbeat_at=now)
            .execution_options(synchronize_session=False),
        )
        if resent:
            to_send.append((job_id, kind))
    return to_send
