"""Celery tasks, one module per job kind. Each is thin: it takes the job id and hands the
kind's body to `workers.runtime.run_job`; the work itself lives in a library module."""
