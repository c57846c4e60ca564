"""The ``velocity_normalization`` job: build a VN training dataset (`workers.datasets`)."""

from __future__ import annotations

from backend.jobs.dispatch import TASK_NAMES
from backend.jobs.models import JobKind
from workers.celery_app import app
from workers.datasets.vn_job import run_vn_job
from workers.runtime import run_job


@app.task(name=TASK_NAMES[JobKind.velocity_normalization])
def velocity_normalization(job_id: str) -> str:
    """Run job ``job_id``; returns how the attempt ended (see `run_job`)."""
    return run_job(job_id, run_vn_job)
