"""The overview: the fleet, the queue, people at work, jobs, labeling and shards, right now.

Every part is a bounded read: counts are SQL aggregates, lists are capped, and only the
last hour's queue waits are loaded (to take their percentiles).
"""

from __future__ import annotations

import datetime as dt
import time

import numpy as np
import redis
from sqlalchemy import and_, case, func, or_, select, union
from sqlalchemy.orm import Session

from backend.admin import schemas as s
from backend.auth.models import Role, User, UserSession
from backend.db import utcnow
from backend.episodes.models import Episode
from backend.fleet.models import Robot, Task
from backend.fleet.service import shard_views
from backend.health.schemas import ComponentHealth
from backend.jobs.models import Job, JobStatus
from backend.labeling.models import (
    DEFAULT_TARGETS,
    EPISODE_LABEL_MODELS,
    ComparisonLabel,
    LabelKind,
)
from backend.labeling.service import all_targets
from backend.labeling.validation import LABELABLE
from backend.queue.models import QueueEntry, QueueStatus, SessionStatus, TeleopSession
from sim_fleet import bus

# Labelers who submitted a label this recently are at work.
LABELER_WINDOW_MIN = 10
# Supervisors who signed in this recently (and are still signed in) are on shift.
SUPERVISOR_SHIFT_H = 8
ACTIVE_JOBS_SHOWN = 50
FAILURES_SHOWN = 20
# Queue waits loaded for the percentiles: more than any one hour of a 100-robot factory.
WAITS_LOADED = 20_000


def fleet(db: Session, client: redis.Redis, heartbeat_timeout_s: float) -> s.FleetOverview:
    """Every robot of the registry or the database, offline ones included."""
    now = time.time()
    live = {e.robot_id: e for e in bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))}
    rows = {r.id: r for r in db.scalars(select(Robot))}
    robots: list[s.FleetRobot] = []
    for rid in sorted(set(live) | set(rows)):
        entry, row = live.get(rid), rows.get(rid)
        online = entry is not None and entry.online(now, heartbeat_timeout_s)
        extra = entry.extra if entry is not None and online else {}
        robots.append(
            s.FleetRobot(
                id=rid,
                shard=entry.shard if entry else (row.shard if row else 0),
                state=entry.state if entry is not None and online else "offline",
                task=entry.task if entry is not None and online else None,
                mode=extra.get("mode") if extra.get("episode_id") else None,
                episode_id=extra.get("episode_id"),
                episode_t_s=extra.get("episode_t_s"),
                maintenance=row.maintenance if row else False,
            )
        )
    by_state: dict[str, int] = {}
    for robot in robots:
        by_state[robot.state] = by_state.get(robot.state, 0) + 1
    online_count = sum(r.state != "offline" for r in robots)
    return s.FleetOverview(total=len(robots), online=online_count, by_state=by_state, robots=robots)


def _percentile(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


def queue(db: Session, now: dt.datetime) -> s.QueueOverview:
    waiting, first = db.execute(
        select(func.count(), func.min(QueueEntry.created_at)).where(
            QueueEntry.status == QueueStatus.waiting
        )
    ).one()
    rows = db.execute(
        select(QueueEntry.created_at, QueueEntry.assigned_at)
        .where(QueueEntry.assigned_at >= now - dt.timedelta(hours=1))
        .order_by(QueueEntry.assigned_at.desc())
        .limit(WAITS_LOADED)
    ).all()
    waits = [
        max(0.0, (assigned - created).total_seconds())
        for created, assigned in rows
        if assigned is not None
    ]
    if first is not None and first.tzinfo is None:
        first = first.replace(tzinfo=dt.UTC)  # func.min bypasses the column type on SQLite
    return s.QueueOverview(
        waiting=int(waiting),
        longest_wait_s=round((now - first).total_seconds(), 3) if first else None,
        assigned_last_hour=len(waits),
        wait_p50_s=_percentile(waits, 50),
        wait_p95_s=_percentile(waits, 95),
    )


def _with_role(db: Session, user_ids: set[int], role: Role) -> int:
    if not user_ids:
        return 0
    query = select(User.roles).where(User.id.in_(user_ids), User.is_active.is_(True))
    return sum(role.value in roles for roles in db.scalars(query))


def people(db: Session, now: dt.datetime) -> s.PeopleOnline:
    sessions = select(TeleopSession.user_id).where(TeleopSession.status == SessionStatus.active)
    queued = select(QueueEntry.user_id).where(
        QueueEntry.status == QueueStatus.waiting, QueueEntry.disconnected_at.is_(None)
    )
    tutors = set(db.scalars(union(sessions, queued)))
    since = now - dt.timedelta(minutes=LABELER_WINDOW_MIN)
    labelers: set[int] = set()
    for model in EPISODE_LABEL_MODELS.values():
        labelers |= set(
            db.scalars(select(model.labeler_id).where(model.created_at >= since).distinct())
        )
    labelers |= set(
        db.scalars(
            select(ComparisonLabel.labeler_id).where(ComparisonLabel.created_at >= since).distinct()
        )
    )
    signed_in = set(
        db.scalars(
            select(UserSession.user_id)
            .where(
                UserSession.created_at >= now - dt.timedelta(hours=SUPERVISOR_SHIFT_H),
                UserSession.revoked_at.is_(None),
                UserSession.expires_at > now,
            )
            .distinct()
        )
    )
    return s.PeopleOnline(
        tutors=_with_role(db, tutors, Role.tutor),
        labelers=_with_role(db, labelers, Role.labeler),
        supervisors=_with_role(db, signed_in, Role.supervisor),
        window_min=LABELER_WINDOW_MIN,
        shift_h=SUPERVISOR_SHIFT_H,
    )


def jobs(db: Session, now: dt.datetime) -> s.JobsOverview:
    day_ago = now - dt.timedelta(hours=24)
    counts = dict(
        db.execute(
            select(Job.status, func.count())
            .where(
                or_(
                    Job.status.in_([JobStatus.running, JobStatus.queued]),
                    Job.finished_at >= day_ago,
                )
            )
            .group_by(Job.status)
        ).all()
    )
    active = db.scalars(
        select(Job)
        .where(Job.status.in_([JobStatus.running, JobStatus.queued]))
        .order_by(case((Job.status == JobStatus.running, 0), else_=1), Job.created_at)
        .limit(ACTIVE_JOBS_SHOWN)
    )
    failures = db.scalars(
        select(Job)
        .where(Job.status == JobStatus.failed, Job.finished_at >= day_ago)
        .order_by(Job.finished_at.desc())
        .limit(FAILURES_SHOWN)
    )
    return s.JobsOverview(
        running=int(counts.get(JobStatus.running, 0)),
        queued=int(counts.get(JobStatus.queued, 0)),
        failed_24h=int(counts.get(JobStatus.failed, 0)),
        succeeded_24h=int(counts.get(JobStatus.succeeded, 0)),
        active=[_job_row(j) for j in active],
        recent_failures=[_job_row(j) for j in failures],
    )


def _job_row(job: Job) -> s.JobRow:
    return s.JobRow(
        id=job.id,
        kind=job.kind,
        status=job.status,
        progress=job.progress,
        message=job.message,
        error=job.error,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
    )


def labeling(db: Session) -> s.LabelingOverview:
    """Per task: labelable episodes, those with any current label, and the backlog per
    episode kind (episodes whose current labels of that kind are below the task's target)."""
    tasks = dict(db.execute(select(Task.id, Task.name).order_by(Task.name)).all())
    goals = all_targets(db)
    labelable = and_(
        Episode.status.in_([status.value for status in LABELABLE]), Episode.deleted_at.is_(None)
    )
    counts = {}
    for kind, model in EPISODE_LABEL_MODELS.items():
        counts[kind] = (
            select(model.episode_id.label("episode_id"), func.count().label("n"))
            .where(model.superseded_at.is_(None))
            .group_by(model.episode_id)
            .subquery(f"n_{kind.value}")
        )
    columns = []
    any_label = []
    for kind, sub in counts.items():
        n = func.coalesce(sub.c.n, 0)
        target = case(
            {task_id: goals[task_id][kind] for task_id in tasks},
            value=Episode.task_id,
            else_=DEFAULT_TARGETS[kind],
        )
        columns.append(func.sum(case((n < target, 1), else_=0)))
        any_label.append(n > 0)
    query = select(
        Episode.task_id,
        func.count(),
        func.sum(case((or_(*any_label), 1), else_=0)),
        *columns,
    ).select_from(Episode)
    for sub in counts.values():
        query = query.outerjoin(sub, sub.c.episode_id == Episode.id)
    found = {
        row[0]: [int(v or 0) for v in row[1:]]
        for row in db.execute(query.where(labelable).group_by(Episode.task_id))
    }
    kinds: list[LabelKind] = list(counts)
    rows = []
    for task_id, name in tasks.items():
        total, labeled, *backlog = found.get(task_id, [0, 0, *([0] * len(kinds))])
        rows.append(
            s.LabelingTask(
                task=name,
                episodes=total,
                labeled=labeled,
                unlabeled=total - labeled,
                backlog={kind.value: n for kind, n in zip(kinds, backlog, strict=True)},
            )
        )
    episodes = sum(r.episodes for r in rows)
    labeled_all = sum(r.labeled for r in rows)
    return s.LabelingOverview(
        episodes=episodes,
        labeled=labeled_all,
        unlabeled=episodes - labeled_all,
        coverage=round(labeled_all / episodes, 4) if episodes else None,
        backlog=sum(sum(r.backlog.values()) for r in rows),
        tasks=rows,
    )


def overview(
    db: Session,
    client: redis.Redis,
    heartbeat_timeout_s: float,
    health: dict[str, ComponentHealth],
) -> s.Overview:
    now = utcnow()
    return s.Overview(
        generated_at=now,
        fleet=fleet(db, client, heartbeat_timeout_s),
        queue=queue(db, now),
        people=people(db, now),
        jobs=jobs(db, now),
        labeling=labeling(db),
        shards=[
            s.ShardTiming.model_validate(v.model_dump())
            for v in shard_views(client, heartbeat_timeout_s)
        ],
        health=health,
    )
