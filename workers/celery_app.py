"""The Celery application, on the Redis broker the rest of dfactory uses.

Delivery is at-least-once: tasks are acknowledged late, re-queued when their worker dies,
and prefetched one at a time so a crash strands at most the job in hand. Job bodies are
idempotent (keyed by job id), which makes a re-delivery harmless: the ``job`` row, not the
broker, says whether a job still has to run (see ``backend.jobs.lifecycle``).

A worker whose main process is killed outright leaves its message unacknowledged until the
broker's visibility timeout; the reconciler thread each worker runs (started on
``worker_ready``) re-queues such jobs as soon as their heartbeat goes stale.

Each worker also writes a heartbeat of its own to Redis (`workers.heartbeat`), which is how
the API's health check sees live workers without a broker round trip.
"""

from __future__ import annotations

from typing import Any

from celery import Celery
from celery.signals import worker_ready, worker_shutdown

from backend.config import get_settings

TASK_MODULES = [
    "workers.tasks.velocity_normalization",
    "workers.tasks.rewards",
    "workers.tasks.train",
    "workers.tasks.evaluate",
    "workers.tasks.export",
    "workers.tasks.render",
]


def make_celery(broker_url: str | None = None) -> Celery:
    url = broker_url or get_settings().require_redis_url()
    app = Celery("dfactory", broker=url, backend=None, include=TASK_MODULES)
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


@worker_ready.connect
def _start_reconciler(sender: Any = None, **_: Any) -> None:
    from workers.heartbeat import start_heartbeat
    from workers.reconciler import start_reconciler

    # sender is the worker's consumer: its node name and the pool it drives.
    name = str(getattr(sender, "hostname", None) or app.main)
    concurrency = int(getattr(getattr(sender, "controller", None), "concurrency", 0) or 0)
    start_heartbeat(str(app.conf.broker_url), name, concurrency)
    start_reconciler(app)


@worker_shutdown.connect
def _stop_reconciler(sender: Any = None, **_: Any) -> None:
    from workers.heartbeat import stop_heartbeat
    from workers.reconciler import stop_reconciler

    stop_reconciler()
    stop_heartbeat()
