"""Celery workers: velocity normalization, rewards, training, export and recovery jobs."""
