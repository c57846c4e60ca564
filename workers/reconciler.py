"""The reconciler: re-queues jobs whose worker died, and re-sends messages that were lost.

Each worker process runs it every `job_reconcile_interval_s` in a thread started when the
worker is ready (`start_reconciler`); `reconcile_jobs` is the same pass, callable directly.
Transitions are compare-and-set updates, so several workers reconciling at once never send
the same job twice for the same stale heartbeat.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from backend.config import Settings, get_settings
from backend.db import session_scope, utcnow
from backend.jobs import lifecycle
from backend.jobs.dispatch import send_job
from workers.runtime import session_factory

log = logging.getLogger(__name__)


def reconcile_jobs(celery_app: Any, settings: Settings | None = None) -> list[str]:
    """One pass: stale running jobs back to queued, then send every job that needs a message.

    ``celery_app`` sends the messages; the caller passes it, so this module never imports
    ``workers.celery_app`` (which starts the reconciler). Returns the ids of the jobs sent.
    The state change commits before any message goes out.
    """
    settings = settings or get_settings()
    to_send: list[tuple[str, str]] = []
    for db in session_scope(session_factory(settings)):
        to_send = lifecycle.requeue_stale(
            db, now=utcnow(), stale_after_s=settings.job_stale_after_s
        )
    for job_id, kind in to_send:
        log.warning("job %s had a stale heartbeat or message; sent again", job_id)
        send_job(celery_app, job_id, kind)
    return [job_id for job_id, _ in to_send]


class Reconciler(threading.Thread):
    """Calls `reconcile_jobs` every ``interval_s`` seconds until `stop` is called."""

    def __init__(self, celery_app: Any, settings: Settings) -> None:
        super().__init__(name="dfactory-reconciler", daemon=True)
        self.celery_app = celery_app
        self.settings = settings
        self._stopped = threading.Event()

    def run(self) -> None:
        # The first pass runs at once: a worker that starts after a crash picks its jobs up.
        while True:
            try:
                reconcile_jobs(self.celery_app, self.settings)
            except Exception:
                # The database or Redis may be briefly away; the next pass tries again.
                log.exception("reconciling jobs failed")
            if self._stopped.wait(self.settings.job_reconcile_interval_s):
                return

    def stop(self) -> None:
        self._stopped.set()


_running: list[Reconciler] = []


def start_reconciler(celery_app: Any, settings: Settings | None = None) -> Reconciler:
    """Start this process's reconciler thread (once)."""
    if not _running:
        reconciler = Reconciler(celery_app, settings or get_settings())
        reconciler.start()
        _running.append(reconciler)
    return _running[0]


def stop_reconciler() -> None:
    while _running:
        _running.pop().stop()
