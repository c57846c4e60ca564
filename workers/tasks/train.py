"""The ``train`` job: train a policy on a dataset and register it (`workers.train.job`)."""

from __future__ import annotations

from backend.jobs.dispatch import TASK_NAMES
from backend.jobs.models import JobKind
from workers.celery_app import app
from workers.runtime import run_job

# Training runs for hours; it resumes from its last checkpoint when an attempt dies.
TRAIN_TIME_LIMIT_S = 24 * 3600


@app.task(
    name=TASK_NAMES[JobKind.train],
    time_limit=TRAIN_TIME_LIMIT_S,
    soft_time_limit=TRAIN_TIME_LIMIT_S - 60,
)
def train(job_id: str) -> str:
    """Run job ``job_id``; returns how the attempt ended (see `run_job`)."""
    # torch is imported by the job body only, so a worker that never trains never loads it.
    from workers.train.job import run_train_job

    return run_job(job_id, run_train_job)
