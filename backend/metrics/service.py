"""The database's side of the metrics: a handful of ``COUNT … GROUP BY`` queries.

Each function runs one or two indexed aggregate queries and returns plain numbers, so a
scrape costs the database a few milliseconds whatever the size of the tables.
"""

from __future__ import annotations

import datetime as dt
from typing import Any, cast

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session

from backend.db import utcnow
from backend.episodes.models import Episode, EpisodeMode, EpisodeStatus
from backend.jobs.models import Job, JobKind, JobStatus
from backend.labeling.models import EPISODE_LABEL_MODELS, ComparisonLabel, LabelKind
from backend.queue.models import QueueEntry, QueueStatus, SessionStatus, TeleopSession
from backend.supervision.models import Alarm, Intervention

# How far back "labels in the last minute" reaches [s].
LABEL_WINDOW_S = 60.0


def jobs_by_kind_and_state(db: Session) -> dict[tuple[str, str], int]:
    """Jobs per (kind, status), every known pair present (0 when none)."""
    counts = {(kind.value, state.value): 0 for kind in JobKind for state in JobStatus}
    rows = db.execute(select(Job.kind, Job.status, func.count()).group_by(Job.kind, Job.status))
    for kind, state, n in rows:
        counts[(str(kind), str(state))] = int(n)
    return counts


def _seconds_between(db: Session, start: Any, end: Any) -> ColumnElement[float | None]:
    """``end - start`` in [s] as SQL (SQLite keeps datetimes as text, PostgreSQL as times)."""
    if db.get_bind().dialect.name == "sqlite":
        seconds: ColumnElement[float | None] = (
            func.julianday(end) - func.julianday(start)
        ) * 86400.0
        return seconds
    return cast(ColumnElement[float | None], func.extract("epoch", end - start))


def episodes_by_mode_and_status(db: Session) -> dict[tuple[str, str], tuple[int, float]]:
    """Episodes not deleted per (mode, status): their number and recorded time in [s]
    (start to end; none yet while recording), every known pair present."""
    counts = {
        (mode.value, state.value): (0, 0.0) for mode in EpisodeMode for state in EpisodeStatus
    }
    recorded_s = func.coalesce(
        func.sum(_seconds_between(db, Episode.started_at, Episode.ended_at)), 0.0
    )
    rows = db.execute(
        select(Episode.mode, Episode.status, func.count(), recorded_s)
        .where(Episode.deleted_at.is_(None))
        .group_by(Episode.mode, Episode.status)
    )
    for mode, state, n, seconds in rows:
        counts[(str(mode), str(state))] = (int(n), float(seconds))
    return counts


def labels_by_kind(db: Session, now: dt.datetime | None = None) -> dict[str, tuple[int, int]]:
    """Per label kind: labels ever stored (a replaced label counts, its successor too) and
    labels stored in the last ``LABEL_WINDOW_S`` seconds."""
    since = (now or utcnow()) - dt.timedelta(seconds=LABEL_WINDOW_S)
    models = {**EPISODE_LABEL_MODELS, LabelKind.comparison: ComparisonLabel}
    counts = {}
    for kind, model in models.items():
        total, recent = db.execute(
            select(func.count(), func.count().filter(model.created_at >= since))
        ).one()
        counts[kind.value] = (int(total), int(recent))
    return counts


def queue_waiting(db: Session, now: dt.datetime | None = None) -> tuple[int, float]:
    """Tutors waiting in the queue and the longest wait among them in [s] (0 when none)."""
    n, oldest = db.execute(
        select(func.count(), func.min(QueueEntry.created_at)).where(
            QueueEntry.status == QueueStatus.waiting
        )
    ).one()
    if not n or oldest is None:
        return 0, 0.0
    return int(n), max(0.0, ((now or utcnow()) - oldest).total_seconds())


def active_teleop_sessions(db: Session) -> int:
    """Tutors (and supervisors who took a robot over) holding a robot now."""
    n = db.scalar(
        select(func.count())
        .select_from(TeleopSession)
        .where(TeleopSession.status == SessionStatus.active)
    )
    return int(n or 0)


def open_alerts_by_reason(db: Session) -> dict[str, int]:
    """Unresolved supervision alerts per reason."""
    rows = db.execute(
        select(Alarm.reason, func.count()).where(Alarm.resolved_at.is_(None)).group_by(Alarm.reason)
    )
    return {str(reason): int(n) for reason, n in rows}


def active_interventions(db: Session) -> int:
    """Robots a supervisor has taken over and not handed back."""
    n = db.scalar(
        select(func.count()).select_from(Intervention).where(Intervention.ended_at.is_(None))
    )
    return int(n or 0)
