"""Queue rules: joining, leaving, positions, and the FIFO matcher's assignment step.

A robot is free when the registry shows it online and idle, it is not in maintenance, no
active teleop session holds it and no policy is deployed on it (``fleet:deployments``).
Waiting tutors are served first come, first served; each takes the first free robot that
can run one of its tasks.
"""

from __future__ import annotations

import datetime as dt
import uuid
from collections.abc import Collection
from dataclasses import dataclass

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.db import utcnow
from backend.episodes.models import Episode
from backend.fleet.models import Robot, Task
from backend.fleet.service import ensure_robot
from backend.queue.models import QueueEntry, QueueStatus, SessionStatus, TeleopSession
from backend.queue.schemas import QueueStatusPublic, SessionInfo
from kit.errors import InvalidInput
from sim_fleet.bus import RegistryEntry

OPEN_STATUSES = (QueueStatus.waiting, QueueStatus.assigned)


@dataclass(frozen=True)
class Assignment:
    user_id: int
    session_id: str
    robot_id: str
    task: str
    instructions: str
    subtasks: list[str]


def open_entry(db: Session, user_id: int) -> QueueEntry | None:
    return db.scalar(
        select(QueueEntry)
        .where(QueueEntry.user_id == user_id, QueueEntry.status.in_(OPEN_STATUSES))
        .order_by(QueueEntry.id.desc())
    )


def active_session(db: Session, user_id: int) -> TeleopSession | None:
    return db.scalar(
        select(TeleopSession).where(
            TeleopSession.user_id == user_id, TeleopSession.status == SessionStatus.active
        )
    )


def join(db: Session, user: User, tasks: list[str]) -> QueueEntry:
    """Join the queue (idempotent: an open entry is returned as is, with tasks updated).

    Raises:
        InvalidInput: an unknown task name (the valid names are listed).
    """
    names = {t.name for t in db.scalars(select(Task))}
    unknown = sorted(set(tasks) - names)
    if unknown:
        raise InvalidInput(f"unknown task(s) {unknown}", detail={"expected": sorted(names)})
    entry = open_entry(db, user.id)
    if entry is None:
        entry = QueueEntry(user_id=user.id, tasks=sorted(set(tasks)))
        db.add(entry)
    elif entry.status == QueueStatus.waiting:
        entry.tasks = sorted(set(tasks))
    entry.disconnected_at = None
    db.flush()
    return entry


def end_session(db: Session, session: TeleopSession, reason: str) -> None:
    session.status = SessionStatus.ended
    session.ended_at = utcnow()
    session.end_reason = reason
    entry = db.scalar(select(QueueEntry).where(QueueEntry.session_id == session.id))
    if entry is not None and entry.status == QueueStatus.assigned:
        entry.status, entry.ended_at = QueueStatus.left, utcnow()
    db.flush()


def withdraw(db: Session, session_id: str, reason: str) -> None:
    """Take back an assignment whose robot was deployed meanwhile, before the tutor heard of
    it: the session ends with ``reason`` and the tutor waits again at the same place."""
    session = db.get(TeleopSession, session_id)
    if session is None or session.status != SessionStatus.active:
        return
    session.status, session.ended_at, session.end_reason = SessionStatus.ended, utcnow(), reason
    entry = db.scalar(select(QueueEntry).where(QueueEntry.session_id == session_id))
    if entry is not None and entry.status == QueueStatus.assigned:
        entry.status, entry.assigned_at, entry.session_id = QueueStatus.waiting, None, None
    db.flush()


def leave(db: Session, user_id: int) -> TeleopSession | None:
    """Leave the queue and give back any robot. Returns the ended session, if there was one."""
    entry = open_entry(db, user_id)
    if entry is not None:
        entry.status, entry.ended_at = QueueStatus.left, utcnow()
    session = active_session(db, user_id)
    if session is not None:
        end_session(db, session, "left")
    db.flush()
    return session


def mark_connected(db: Session, user_id: int, connected: bool) -> None:
    entry = open_entry(db, user_id)
    if entry is not None:
        entry.disconnected_at = None if connected else utcnow()
        db.flush()


def waiting_entries(db: Session) -> list[QueueEntry]:
    return list(
        db.scalars(
            select(QueueEntry)
            .where(QueueEntry.status == QueueStatus.waiting)
            .order_by(QueueEntry.created_at, QueueEntry.id)
        )
    )


def mean_episode_s(db: Session) -> float:
    """Mean duration of the last 50 finished episodes in [s] (60 s before there are any)."""
    rows = db.execute(
        select(Episode.started_at, Episode.ended_at)
        .where(Episode.ended_at.is_not(None))
        .order_by(Episode.ended_at.desc())
        .limit(50)
    ).all()
    durations = [(end - start).total_seconds() for start, end in rows if end is not None]
    return sum(durations) / len(durations) if durations else 60.0


def status(db: Session, user_id: int, robots_online: int) -> QueueStatusPublic:
    session = active_session(db, user_id)
    if session is not None:
        task = db.get(Task, session.task_id)
        return QueueStatusPublic(
            status=QueueStatus.assigned,
            session=SessionInfo(
                id=session.id, robot_id=session.robot_id, task=task.name if task else ""
            ),
        )
    entry = open_entry(db, user_id)
    if entry is None:
        last = db.scalar(
            select(QueueEntry).where(QueueEntry.user_id == user_id).order_by(QueueEntry.id.desc())
        )
        return QueueStatusPublic(status=last.status if last else "none")
    ahead = (
        db.scalar(
            select(func.count())
            .select_from(QueueEntry)
            .where(QueueEntry.status == QueueStatus.waiting, QueueEntry.id < entry.id)
        )
        or 0
    )
    # Little's law: the queue ahead drains at (robots / mean episode time).
    wait = (ahead + 1) * mean_episode_s(db) / max(robots_online, 1)
    return QueueStatusPublic(
        status=entry.status,
        position=ahead + 1,
        estimated_wait_s=round(wait, 1),
        tasks=entry.tasks,
    )


def expire_disconnected(db: Session, grace_s: float) -> list[TeleopSession]:
    """Expire entries whose tutor has been gone longer than the grace period.

    Returns the sessions that ended because of it (their robots must be released).
    """
    cutoff = utcnow() - dt.timedelta(seconds=grace_s)
    ended = []
    for entry in db.scalars(
        select(QueueEntry).where(
            QueueEntry.status.in_(OPEN_STATUSES), QueueEntry.disconnected_at < cutoff
        )
    ):
        entry.status, entry.ended_at = QueueStatus.expired, utcnow()
        session = active_session(db, entry.user_id)
        if session is not None:
            end_session(db, session, "tutor disconnected")
            entry.status = QueueStatus.expired
            ended.append(session)
    db.flush()
    return ended


def match(
    db: Session,
    registry: list[RegistryEntry],
    now_s: float,
    timeout_s: float,
    deployed: Collection[str] = (),
) -> list[Assignment]:
    """Assign waiting tutors to free robots, first come first served.

    ``deployed``: the robots of ``fleet:deployments``, which belong to their policy even
    before their shard has applied the deploy (their registry entry still says idle).
    """
    waiting = waiting_entries(db)
    if not waiting:
        return []
    busy = set(
        db.scalars(
            select(TeleopSession.robot_id).where(TeleopSession.status == SessionStatus.active)
        )
    )
    robots = {r.id: r for r in db.scalars(select(Robot))}
    free = [
        e
        for e in registry
        if e.online(now_s, timeout_s)
        and e.state == "idle"
        # A deployed robot belongs to its policy until it is undeployed.
        and e.extra.get("mode", "teleop") != "policy"
        and e.robot_id not in busy
        and e.robot_id not in deployed
        and not (robots.get(e.robot_id) and robots[e.robot_id].maintenance)
    ]
    tasks = {t.name: t for t in db.scalars(select(Task).order_by(Task.name))}
    made: list[Assignment] = []
    for entry in waiting:
        for robot in free:
            allowed = robots[robot.robot_id].allowed_tasks if robot.robot_id in robots else []
            choice = _pick_task(entry.tasks, allowed, list(tasks))
            if choice is None:
                continue
            task = tasks[choice]
            ensure_robot(db, robot.robot_id, robot.shard)
            session = TeleopSession(
                id=uuid.uuid4().hex,
                user_id=entry.user_id,
                robot_id=robot.robot_id,
                task_id=task.id,
            )
            db.add(session)
            entry.status, entry.assigned_at, entry.session_id = (
                QueueStatus.assigned,
                utcnow(),
                session.id,
            )
            free.remove(robot)
            made.append(
                Assignment(
                    entry.user_id,
                    session.id,
                    robot.robot_id,
                    task.name,
                    task.instructions,
                    list(task.subtasks),
                )
            )
            break
    db.flush()
    return made


def lost_assignments(
    db: Session,
    registry: list[RegistryEntry],
    now_s: float,
    timeout_s: float,
    settle_s: float,
) -> list[Assignment]:
    """Active sessions whose robot is online without them, to be assigned to it again.

    A shard that restarted (it crashed, or its recorder did) comes back with its robots
    unassigned, while the database still gives them to their tutors; the tutors' commands
    would be refused for good. Sessions younger than ``settle_s`` [s] are left alone: their
    ``assign`` request may still be on its way to the shard.
    """
    online = {e.robot_id: e for e in registry if e.online(now_s, timeout_s)}
    cutoff = utcnow() - dt.timedelta(seconds=settle_s)
    lost: list[Assignment] = []
    for session in db.scalars(
        select(TeleopSession).where(
            TeleopSession.status == SessionStatus.active, TeleopSession.started_at < cutoff
        )
    ):
        entry = online.get(session.robot_id)
        if entry is None or entry.extra.get("session") == session.id:
            continue
        task = db.get(Task, session.task_id)
        if task is None:
            continue
        lost.append(
            Assignment(
                session.user_id,
                session.id,
                session.robot_id,
                task.name,
                task.instructions,
                list(task.subtasks),
            )
        )
    return lost


def _pick_task(wanted: list[str], allowed: list[str], catalog: list[str]) -> str | None:
    """First task the tutor wants that the robot may run (empty lists mean 'any')."""
    candidates = wanted or catalog
    for name in candidates:
        if not allowed or name in allowed:
            return name
    return None
