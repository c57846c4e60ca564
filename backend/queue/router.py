"""Queue endpoints: join, leave, my status, and the overview for supervisors and admins."""

from __future__ import annotations

from fastapi import APIRouter, Request
from sqlalchemy import select

from backend.auth.dependencies import SupervisorOnly, TutorOnly
from backend.dependencies import RedisDep, SessionDep, SettingsDep, on_commit
from backend.fleet.models import Task
from backend.fleet.service import robots_online
from backend.queue import service
from backend.queue.matcher import release
from backend.queue.models import SessionStatus, TeleopSession
from backend.queue.schemas import (
    QueueEntryPublic,
    QueueJoin,
    QueueOverview,
    QueueStatusPublic,
    SessionInfo,
)

router = APIRouter(prefix="/api", tags=["queue"])


@router.post("/queue/join", response_model=QueueStatusPublic)
def join_queue(
    body: QueueJoin,
    principal: TutorOnly,
    request: Request,
    db: SessionDep,
    redis_client: RedisDep,
    settings: SettingsDep,
) -> QueueStatusPublic:
    service.join(db, principal.user, body.tasks)
    on_commit(db, request.app.state.matcher.wake.set)
    return service.status(
        db, principal.user.id, robots_online(redis_client, settings.heartbeat_timeout_s)
    )


@router.get("/queue/me", response_model=QueueStatusPublic)
def my_queue_status(
    principal: TutorOnly, db: SessionDep, redis_client: RedisDep, settings: SettingsDep
) -> QueueStatusPublic:
    return service.status(
        db, principal.user.id, robots_online(redis_client, settings.heartbeat_timeout_s)
    )


@router.post("/queue/leave", response_model=QueueStatusPublic)
def leave_queue(
    principal: TutorOnly, request: Request, db: SessionDep, redis_client: RedisDep
) -> QueueStatusPublic:
    ended = service.leave(db, principal.user.id)
    if ended is not None:
        on_commit(db, lambda: release(redis_client, ended, "left the queue"))
        on_commit(db, request.app.state.matcher.wake.set)
    return QueueStatusPublic(status="left")


@router.post("/teleop/release", response_model=QueueStatusPublic)
def release_robot(
    principal: TutorOnly, request: Request, db: SessionDep, redis_client: RedisDep
) -> QueueStatusPublic:
    """Give the robot back; the tutor leaves the queue too (join again for another robot)."""
    return leave_queue(principal, request, db, redis_client)


@router.get("/queue", response_model=QueueOverview)
def queue_overview(_: SupervisorOnly, db: SessionDep) -> QueueOverview:
    """Every waiting tutor (by user id) and every active session."""
    waiting = service.waiting_entries(db)
    sessions = db.execute(
        select(TeleopSession, Task.name)
        .join(Task, Task.id == TeleopSession.task_id)
        .where(TeleopSession.status == SessionStatus.active)
    ).all()
    return QueueOverview(
        waiting=[
            QueueEntryPublic(
                id=e.id, user_id=e.user_id, tasks=e.tasks, status=e.status, position=k + 1
            )
            for k, e in enumerate(waiting)
        ],
        sessions=[SessionInfo(id=s.id, robot_id=s.robot_id, task=name) for s, name in sessions],
    )
