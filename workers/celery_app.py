"""The Celery application, on the Redis broker the rest of dfactory uses.

Delivery is at-least-once: tasks are acknowledged late, re-queued when their worker dies,
and prefetched one at a time so a crash strands at most the job in hand. Job bodies are
idempotent (keyed by job id), which makes a re-delivery harmless.
"""

from __future__ import annotations

from celery import Celery

from backend.config import get_settings


def make_celery(broker_url: str | None = None) -> Celery:
    url = broker_url or get_settings().require_redis_url()
    app = Celery("dfactory", broker=url, backend=None, include=[])
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_time_limit=3600,
        task_soft_time_limit=3500,
        task_default_queue="dfactory",
        task_serializer="json",
        accept_content=["json"],
        broker_connection_retry_on_startup=True,
        # A job runs longer than Redis' default 1 h visibility timeout would allow.
        broker_transport_options={"visibility_timeout": 4 * 3600},
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
        task_ignore_result=True,
    )
    return app


app = make_celery()
