"""Running one job attempt inside a worker: claim it, report progress, publish or fail.

``run_job`` is the one loop every job kind shares. It re-fetches the job by id, claims an
attempt (`backend.jobs.lifecycle.claim`), runs the kind's body with a `JobContext`, and ends
the attempt. The body returns a `JobOutcome` whose ``publish`` runs inside the transaction
that marks the job succeeded, after the job row is locked, so an artifact is made visible
only by the attempt that owns the job, exactly once.

Each worker process builds its own engine on first use; engines never cross a fork.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from backend.config import Settings, get_settings
from backend.db import make_engine, make_session_factory, session_scope, utcnow
from backend.jobs import lifecycle
from backend.jobs.errors import JobCancelled, JobStopped
from backend.jobs.models import JobStatus

log = logging.getLogger(__name__)

# Progress reports closer together than this are folded into the next one.
REPORT_INTERVAL_S = 0.25

_engines: dict[str, Engine] = {}
_factories: dict[str, sessionmaker[Session]] = {}


def session_factory(settings: Settings | None = None) -> sessionmaker[Session]:
    """The session factory of this process for the configured database."""
    settings = settings or get_settings()
    factory = _factories.get(settings.database_url)
    if factory is None:
        engine = _engines[settings.database_url] = make_engine(
            settings.database_url, busy_timeout_s=settings.database_busy_timeout_s
        )
        factory = _factories[settings.database_url] = make_session_factory(engine)
    return factory


def _forget_inherited_engines() -> None:
    # A forked pool process must not use, nor close, the connections of its parent's engines.
    for engine in _engines.values():
        engine.dispose(close=False)
    _engines.clear()
    _factories.clear()


os.register_at_fork(after_in_child=_forget_inherited_engines)


class JobInputError(Exception):
    """The job's inputs cannot make a result (no readable episode, nothing moves, ...)."""


@dataclass
class JobOutcome:
    """What a job body made.

    result: JSON stored on the job row.
    publish: run in the final transaction, after the job row is locked; it makes the
        artifact visible (rename into place, register its row). None when there is none.
    discard: run when the attempt ends without publishing (cancelled, superseded, failed).
    """

    result: dict[str, Any]
    publish: Callable[[Session], None] | None = None
    discard: Callable[[], None] | None = None


@dataclass
class JobContext:
    """The running attempt, as its body sees it."""

    job_id: str
    kind: str
    attempt: int
    params: dict[str, Any]
    settings: Settings
    sessions: sessionmaker[Session]
    _last_report: float = field(default=0.0, repr=False)

    def report(
        self,
        progress: float,
        message: str,
        *,
        force: bool = False,
        result: dict[str, Any] | None = None,
    ) -> None:
        """Record progress in [0, 1] with a message and renew the heartbeat; ``result``, when
        given, is stored as the job's partial result (see `lifecycle.beat`).

        Reports within `REPORT_INTERVAL_S` of the last one are skipped unless ``force``.
        Raises JobCancelled or JobSuperseded when this attempt must stop.
        """
        now = time.monotonic()
        if not force and now - self._last_report < REPORT_INTERVAL_S:
            return
        self._last_report = now
        for db in session_scope(self.sessions):
            lifecycle.beat(
                db,
                self.job_id,
                self.attempt,
                progress=progress,
                message=message,
                now=utcnow(),
                result=result,
            )


JobBody = Callable[[JobContext], JobOutcome]


def run_job(job_id: str, body: JobBody, settings: Settings | None = None) -> str:
    """Run one attempt of job ``job_id`` with ``body``; returns how the attempt ended.

    The return value is "skipped" (ended already, or a live attempt holds it), "succeeded",
    "failed", "cancelled" or "superseded". Raises JobNotFound when there is no such job.
    """
    settings = settings or get_settings()
    sessions = session_factory(settings)
    claim = None
    for db in session_scope(sessions):
        claim = lifecycle.claim(db, job_id, now=utcnow(), stale_after_s=settings.job_stale_after_s)
    if claim is None:
        log.info("job %s: nothing to do (ended, held by a live attempt or out of attempts)", job_id)
        return "skipped"
    ctx = JobContext(job_id, claim.kind, claim.attempt, claim.params, settings, sessions)
    outcome: JobOutcome | None = None
    try:
        outcome = body(ctx)
        for db in session_scope(sessions):
            lifecycle.finish(
                db,
                job_id,
                ctx.attempt,
                status=JobStatus.succeeded,
                now=utcnow(),
                result=outcome.result,
            )
            if outcome.publish is not None:
                outcome.publish(db)
        return "succeeded"
    except JobStopped as exc:
        _discard(outcome)
        log.info("job %s attempt %d stopped: %s", job_id, ctx.attempt, exc)
        return "cancelled" if isinstance(exc, JobCancelled) else "superseded"
    except Exception as exc:
        _discard(outcome)
        if isinstance(exc, JobInputError | ValueError):
            log.warning("job %s attempt %d failed: %s", job_id, ctx.attempt, exc)
            error = str(exc)
        elif isinstance(exc, SoftTimeLimitExceeded):
            error = "the job ran past its time limit"
        else:
            log.exception("job %s attempt %d failed", job_id, ctx.attempt)
            error = f"{type(exc).__name__}: {exc}"
        try:
            for db in session_scope(sessions):
                lifecycle.finish(
                    db, job_id, ctx.attempt, status=JobStatus.failed, now=utcnow(), error=error
                )
        except JobStopped:
            return "superseded"
        return "failed"


def _discard(outcome: JobOutcome | None) -> None:
    if outcome is not None and outcome.discard is not None:
        try:
            outcome.discard()
        except OSError:
            log.warning("could not discard a job's unpublished output", exc_info=True)
