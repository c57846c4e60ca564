"""The ``export_lerobot`` job: a dataset in LeRobot's v3.0 layout (`workers.export`)."""

from __future__ import annotations

from backend.jobs.dispatch import TASK_NAMES
from backend.jobs.models import JobKind
from workers.celery_app import app
from workers.export.job import run_export_job
from workers.runtime import run_job


@app.task(name=TASK_NAMES[JobKind.export_lerobot])
def export_lerobot(job_id: str) -> str:
    """Run job ``job_id``; returns how the attempt ended (see `run_job`)."""
    return run_job(job_id, run_export_job)
