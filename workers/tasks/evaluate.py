"""The ``evaluate`` job (`workers.evaluate.job`)."""

from __future__ import annotations

from backend.jobs.dispatch import TASK_NAMES
from backend.jobs.models import JobKind
from workers.celery_app import app
from workers.evaluate.job import run_evaluate_job
from workers.runtime import run_job


@app.task(name=TASK_NAMES[JobKind.evaluate])
def evaluate(job_id: str) -> str:
    """Run job ``job_id``; returns how the attempt ended (see `run_job`)."""
    return run_job(job_id, run_evaluate_job)
