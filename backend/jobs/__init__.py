"""Background jobs: the authoritative job state in SQL, executed by Celery workers."""
