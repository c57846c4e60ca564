"""The ``train`` job end to end: a recorded dataset in, exactly one registered policy out,
with its loss history on the job as it trains, cancel, and a SIGKILLed worker resuming from
its last checkpoint."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.config import Settings
from backend.datasets.models import Dataset
from backend.jobs import service as jobs_service
from backend.jobs.models import JobKind
from backend.policies.models import Policy
from tests.factories import make_user
from tests.workers.support import (
    TASK,
    job_row,
    make_task,
    record_episodes,
    running_worker,
    start_worker,
    stop_worker,
)
from workers.celery_app import make_celery
from workers.datasets.vn_job import run_vn_job
from workers.runtime import run_job
from workers.train.job import WORK_PREFIX, policy_id_for, run_train_job

TINY = {"hidden_dim": 32, "n_layers": 2, "horizon": 8, "n_action_steps": 4, "batch_size": 32}


@pytest.fixture()
def dataset(db: Session, settings: Settings) -> tuple[Dataset, User]:
    """A VN dataset of six recorded demonstrations, published by its job; and an admin."""
    admin, tutor = make_user(db, "admin"), make_user(db, "tutor")
    record_episodes(db, settings, make_task(db), tutor, 6, seed=3)
    job = jobs_service.submit_job(
        db,
        make_celery(str(settings.redis_url)),
        admin,
        JobKind.velocity_normalization,
        {"task": TASK, "vn": {"rate_hz": 10.0}},
    )
    db.commit()
    assert run_job(job.id, run_vn_job, settings) == "succeeded"
    row = db.scalar(select(Dataset).where(Dataset.job_id == job.id))
    assert row is not None
    return row, admin


def submit_train(
    db: Session, settings: Settings, admin: User, dataset: Dataset, **params: Any
) -> str:
    job = jobs_service.submit_job(
        db,
        make_celery(str(settings.redis_url)),
        admin,
        JobKind.train,
        {"dataset_id": dataset.id, **TINY, **params},
    )
    db.commit()
    return job.id


def policies_dir(settings: Settings) -> Path:
    return settings.artifacts_dir / "policies"


def test_train_job_registers_one_policy_with_its_loss_history(
    db: Session, settings: Settings, dataset: tuple[Dataset, User]
) -> None:
    row, admin = dataset
    job_id = submit_train(db, settings, admin, row, steps=60, checkpoint_every=20)

    assert run_job(job_id, run_train_job, settings) == "succeeded"
    assert run_job(job_id, run_train_job, settings) == "skipped"
    job = job_row(db, job_id)
    [policy] = db.scalars(select(Policy)).all()
    assert policy.id == policy_id_for(job_id) == job.result["policy_id"]  # type: ignore[index]
    assert (policy.job_id, policy.dataset_id, policy.head, policy.objective) == (
        job_id,
        row.id,
        "chunk",
        "bc",
    )
    assert policy.created_by == admin.id and policy.status == "active"
    folder = settings.storage_dir / policy.checkpoint_path
    assert {"config.json", "stats.json", "metrics.json", "loss.png"} <= {
        p.name for p in folder.iterdir()
    }
    assert policy.config["policy"]["hidden_dim"] == 32
    history = job.result["history"]  # type: ignore[index]
    assert history and history[-1]["step"] == 60
    assert all(h["train_loss"] > 0 for h in history)
    assert policy.metrics["steps"] == 60 and len(policy.metrics["history"]) == len(history)
    # Only the published folder is left: no staging, no resumable states.
    assert [p.name for p in policies_dir(settings).iterdir()] == [policy.id]


def test_a_train_job_that_cannot_train_fails_with_the_reason(
    db: Session, settings: Settings, dataset: tuple[Dataset, User]
) -> None:
    row, admin = dataset
    # No reward artifact was built into the dataset: advantage weighting has nothing to use.
    job_id = submit_train(db, settings, admin, row, steps=20, objective="awbc")
    assert run_job(job_id, run_train_job, settings) == "failed"
    assert "reward" in (job_row(db, job_id).error or "")
    assert db.scalar(select(func.count()).select_from(Policy)) == 0


def test_cancelling_a_running_train_job_stops_it_without_a_policy(
    db: Session, settings: Settings, dataset: tuple[Dataset, User]
) -> None:
    row, admin = dataset
    job_id = submit_train(db, settings, admin, row, steps=100_000, checkpoint_every=50)
    ended: list[str] = []
    runner = threading.Thread(target=lambda: ended.append(run_job(job_id, run_train_job, settings)))
    runner.start()
    try:
        deadline = time.monotonic() + 60
        while not (job_row(db, job_id).result or {}).get("history"):
            assert time.monotonic() < deadline, "no epoch was reported"
            time.sleep(0.1)
        jobs_service.cancel_job(db, job_id, admin)
        db.commit()
    finally:
        runner.join(timeout=30)
    assert ended == ["cancelled"]
    assert db.scalar(select(func.count()).select_from(Policy)) == 0
    assert list(policies_dir(settings).iterdir()) == []


def test_a_worker_killed_mid_training_resumes_and_yields_exactly_one_policy(
    db: Session, settings: Settings, dataset: tuple[Dataset, User]
) -> None:
    row, admin = dataset
    fast = {"DFACTORY_JOB_STALE_AFTER_S": "5", "DFACTORY_JOB_RECONCILE_INTERVAL_S": "0.5"}
    first = start_worker(settings, **fast)
    work = policies_dir(settings)
    try:
        job_id = submit_train(db, settings, admin, row, steps=600, checkpoint_every=25)
        work = policies_dir(settings) / f"{WORK_PREFIX}{policy_id_for(job_id)}" / "checkpoints"
        deadline = time.monotonic() + 60
        while not any(p.name.startswith("step_") for p in work.glob("step_*")):
            assert time.monotonic() < deadline, "no checkpoint was written"
            time.sleep(0.02)
    finally:
        stop_worker(first, signal.SIGKILL)
    killed = job_row(db, job_id)
    assert (killed.status, killed.attempts) == ("running", 1), "killed mid-training"
    [saved] = [int(p.name.removeprefix("step_")) for p in work.glob("step_*")]
    assert 0 < saved < 600

    with running_worker(settings, **fast):
        deadline = time.monotonic() + 120
        while job_row(db, job_id).status not in ("succeeded", "failed", "cancelled"):
            assert time.monotonic() < deadline, "the job did not finish after the restart"
            time.sleep(0.2)
    done = job_row(db, job_id)
    assert done.status == "succeeded", done.error
    assert done.attempts == 2
    result = done.result or {}
    # It went on from a checkpoint at or after the one seen before the kill, not from 0.
    assert result["resumed_from_step"] >= saved and result["steps"] == 600
    steps = [h["step"] for h in result["history"]]
    assert steps == sorted(steps) and steps[-1] == 600
    [policy] = db.scalars(select(Policy)).all()
    assert policy.job_id == job_id and policy.metrics["steps"] == 600
    assert [p.name for p in policies_dir(settings).iterdir()] == [policy.id]
