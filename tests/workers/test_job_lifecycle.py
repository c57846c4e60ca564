"""The job lifecycle in a worker process: reconciling, claiming, cancelling, re-running."""

from __future__ import annotations

import datetime as dt
import json
import uuid

import pytest
import redis
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.datasets.models import Dataset
from backend.db import utcnow
from backend.jobs import lifecycle
from backend.jobs import service as jobs_service
from backend.jobs.models import Job, JobKind, JobStatus
from tests.factories import make_user
from tests.workers.support import TASK, job_row, make_task, record_episodes, register_episodes
from workers.celery_app import make_celery
from workers.datasets.publish import dataset_id_for
from workers.datasets.vn_job import run_vn_job
from workers.reconciler import reconcile_jobs
from workers.runtime import JobContext, JobOutcome, run_job


def make_job(db: Session, status: JobStatus, *, beat_s_ago: float, attempts: int = 0) -> str:
    """A job row whose heartbeat (and creation) lies ``beat_s_ago`` seconds back."""
    now = utcnow()
    job = Job(
        id=str(uuid.uuid4()),
        kind=JobKind.velocity_normalization,
        status=status,
        params={},
        attempts=attempts,
        created_at=now - dt.timedelta(seconds=beat_s_ago),
        heartbeat_at=now - dt.timedelta(seconds=beat_s_ago),
    )
    db.add(job)
    db.commit()
    return job.id


def sent_ids(client: redis.Redis) -> list[str]:
    return [json.loads(m)["headers"]["id"] for m in client.lrange("dfactory", 0, -1)]


def test_reconciler_requeues_stale_jobs_only(
    db: Session, settings: Settings, redis_client: redis.Redis
) -> None:
    stale = settings.job_stale_after_s
    dead = make_job(db, JobStatus.running, beat_s_ago=stale + 5, attempts=1)
    alive = make_job(db, JobStatus.running, beat_s_ago=1, attempts=1)
    lost = make_job(db, JobStatus.queued, beat_s_ago=stale + 5)
    waiting = make_job(db, JobStatus.queued, beat_s_ago=1)
    hopeless = make_job(db, JobStatus.running, beat_s_ago=stale + 5, attempts=3)
    celery_app = make_celery(str(settings.redis_url))

    assert sorted(reconcile_jobs(celery_app, settings)) == sorted([dead, lost])
    assert sorted(sent_ids(redis_client)) == sorted([dead, lost])
    assert (job_row(db, dead).status, job_row(db, dead).attempts) == ("queued", 1)
    assert job_row(db, alive).status == "running"
    assert job_row(db, waiting).status == "queued"
    assert job_row(db, hopeless).status == "failed"
    assert "3 attempts" in (job_row(db, hopeless).error or "")
    # A second pass right away sends nothing: each send renews the job's heartbeat.
    assert reconcile_jobs(celery_app, settings) == []


def test_claim_drops_duplicates_of_a_live_attempt(db: Session) -> None:
    job_id = make_job(db, JobStatus.queued, beat_s_ago=0)
    first = lifecycle.claim(db, job_id, now=utcnow(), stale_after_s=60)
    db.commit()
    assert first is not None and first.attempt == 1
    assert lifecycle.claim(db, job_id, now=utcnow(), stale_after_s=60) is None
    later = utcnow() + dt.timedelta(seconds=61)
    second = lifecycle.claim(db, job_id, now=later, stale_after_s=60)
    db.commit()
    assert second is not None and second.attempt == 2
    with pytest.raises(lifecycle.JobSuperseded):
        lifecycle.beat(db, job_id, 1, progress=0.5, message="late", now=later)


def test_cancel_while_running_stops_the_attempt(db: Session, settings: Settings) -> None:
    admin = make_user(db, "admin")
    job_id = make_job(db, JobStatus.queued, beat_s_ago=0)
    published: list[str] = []

    def body(ctx: JobContext) -> JobOutcome:
        ctx.report(0.1, "working", force=True)
        jobs_service.cancel_job(db, ctx.job_id, admin)
        db.commit()
        ctx.report(0.2, "still working", force=True)
        return JobOutcome(result={}, publish=lambda _db: published.append("yes"))

    assert run_job(job_id, body, settings) == "cancelled"
    assert job_row(db, job_id).status == "cancelled" and published == []
    assert run_job(job_id, body, settings) == "skipped"


def test_rerun_replaces_a_half_published_dataset(db: Session, settings: Settings) -> None:
    admin, tutor = make_user(db, "admin"), make_user(db, "tutor")
    episode_ids = record_episodes(db, settings, make_task(db), tutor, 8, seed=2)
    celery_app = make_celery(str(settings.redis_url))
    job = jobs_service.submit_job(
        db, celery_app, admin, JobKind.velocity_normalization, {"task": TASK}
    )
    db.commit()
    assert job.params["episode_ids"] == episode_ids
    # An earlier attempt renamed its folder into place, then died before its commit.
    final = settings.artifacts_dir / "datasets" / dataset_id_for(job.id)
    final.mkdir(parents=True)
    (final / "frames.parquet").write_bytes(b"half")

    assert run_job(job.id, run_vn_job, settings) == "succeeded"
    assert run_job(job.id, run_vn_job, settings) == "skipped"
    rows = db.scalars(select(Dataset).where(Dataset.job_id == job.id)).all()
    assert len(rows) == 1 and rows[0].episode_count == 8
    assert (final / "frames.parquet").read_bytes()[:4] == b"PAR1"
    assert sorted(p.name for p in final.parent.iterdir()) == [final.name]
    assert db.scalar(select(func.count()).select_from(Dataset)) == 1


def test_a_job_whose_episodes_cannot_be_read_fails_with_the_reason(
    db: Session, settings: Settings
) -> None:
    admin, tutor = make_user(db, "admin"), make_user(db, "tutor")
    register_episodes(db, make_task(db), tutor, ["episodes/2025/02/03/missing.mcap"])
    job = jobs_service.submit_job(
        db,
        make_celery(str(settings.redis_url)),
        admin,
        JobKind.velocity_normalization,
        {"task": TASK},
    )
    db.commit()

    assert run_job(job.id, run_vn_job, settings) == "failed"
    failed = job_row(db, job.id)
    assert failed.status == "failed" and failed.finished_at is not None
    assert "none of the 1 episodes could be used" in (failed.error or "")
    assert "missing.mcap" in (failed.error or "")
    assert not any((settings.artifacts_dir / "datasets").iterdir()), "staging removed"
