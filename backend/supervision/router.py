"""Supervision endpoints: needs-help alerts, takeover and hand-back of policy robots.

Supervisors and admins only. A takeover gives the supervisor a teleop session on the robot:
they drive it through the tutor WebSocket (``/api/teleop/ws``) with the teleop controls.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query

from backend.auth.dependencies import SupervisorOnly
from backend.dependencies import CommitOnReturnRoute, RedisDep, SessionDep, SettingsDep
from backend.supervision import schemas as s
from backend.supervision import service

router = APIRouter(prefix="/api", tags=["supervision"], route_class=CommitOnReturnRoute)
RobotId = Annotated[str, Path(max_length=32, description="a robot id, e.g. r00-01")]


@router.get("/alerts", response_model=s.AlertsPublic)
def list_alerts(
    _: SupervisorOnly,
    db: SessionDep,
    open: Annotated[bool, Query(description="only the alerts no one has resolved")] = True,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> s.AlertsPublic:
    """Needs-help alerts of policy episodes, most urgent first, then oldest first."""
    return service.list_alerts(db, open, limit)


@router.get("/supervision/robots", response_model=s.SupervisedRobotsPublic)
def supervised_robots(
    _: SupervisorOnly, db: SessionDep, redis_client: RedisDep, settings: SettingsDep
) -> s.SupervisedRobotsPublic:
    """The deployed robots: state, task, subtask progress, episode time, policy, alert."""
    return service.supervised_robots(db, redis_client, settings.heartbeat_timeout_s)


@router.get("/interventions", response_model=s.InterventionsPublic)
def list_interventions(
    _: SupervisorOnly,
    db: SessionDep,
    episode_id: Annotated[str | None, Query(max_length=36)] = None,
    robot_id: Annotated[str | None, Query(max_length=32)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> s.InterventionsPublic:
    """Supervisor interventions (takeover to hand-back), newest first."""
    return service.list_interventions(db, episode_id, robot_id, limit)


@router.post(
    "/robots/{robot_id}/takeover",
    response_model=s.TakeoverResult,
    responses={
        409: {
            "description": "the robot runs no policy episode now, another supervisor holds "
            "it, or you already drive another robot"
        }
    },
)
def take_over(
    robot_id: RobotId,
    body: s.TakeoverRequest,
    principal: SupervisorOnly,
    db: SessionDep,
    redis_client: RedisDep,
    settings: SettingsDep,
) -> s.TakeoverResult:
    """Pause the policy on the robot, hold it and give you its teleop session."""
    return service.take_over(
        db, redis_client, robot_id, principal.user, body, settings.heartbeat_timeout_s
    )


@router.post(
    "/robots/{robot_id}/handback",
    response_model=s.InterventionPublic,
    responses={409: {"description": "the robot is not taken over"}},
)
def hand_back(
    robot_id: RobotId,
    body: s.HandbackRequest,
    principal: SupervisorOnly,
    db: SessionDep,
    redis_client: RedisDep,
) -> s.InterventionPublic:
    """Give the robot back to its policy (resume) or end its episode (end)."""
    return service.hand_back(db, redis_client, robot_id, principal.user, body)
