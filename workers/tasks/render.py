"""The ``render`` job: an episode's cameras as MP4 videos (`workers.render`)."""

from __future__ import annotations

from backend.jobs.dispatch import TASK_NAMES
from backend.jobs.models import JobKind
from workers.celery_app import app
from workers.render.job import run_render_job
from workers.runtime import run_job


@app.task(name=TASK_NAMES[JobKind.render])
def render(job_id: str) -> str:
    """Run job ``job_id``; returns how the attempt ended (see `run_job`)."""
    return run_job(job_id, run_render_job)
