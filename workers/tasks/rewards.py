"""The ``rewards`` and ``rating_refit`` jobs (`workers.rewards.job`)."""

from __future__ import annotations

from backend.jobs.dispatch import TASK_NAMES
from backend.jobs.models import JobKind
from workers.celery_app import app
from workers.rewards.job import run_refit_job, run_reward_job
from workers.runtime import run_job


@app.task(name=TASK_NAMES[JobKind.rewards])
def rewards(job_id: str) -> str:
    """Run job ``job_id``; returns how the attempt ended (see `run_job`)."""
    return run_job(job_id, run_reward_job)


@app.task(name=TASK_NAMES[JobKind.rating_refit])
def rating_refit(job_id: str) -> str:
    """Run job ``job_id``; returns how the attempt ended (see `run_job`)."""
    return run_job(job_id, run_refit_job)
