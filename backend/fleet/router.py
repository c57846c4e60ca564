"""Fleet endpoints: robots (live view, admin settings) and the task catalog.

The live fleet is for supervisors and admins; only admins, who run the hosts, see the
shards' process ids.
"""

from __future__ import annotations

from fastapi import APIRouter

from backend.auth.dependencies import AdminOnly, AnyUser, Principal, SupervisorOnly
from backend.auth.models import Role
from backend.dependencies import RedisDep, SessionDep, SettingsDep
from backend.fleet import service
from backend.fleet.schemas import (
    RobotPublic,
    RobotsPublic,
    RobotUpdate,
    ShardPublic,
    TaskPublic,
)
from kit.errors import NotFound

router = APIRouter(prefix="/api", tags=["fleet"])


def _is_admin(principal: Principal) -> bool:
    return Role.admin.value in principal.user.roles


def _robot_for(principal: Principal, view: RobotPublic) -> RobotPublic:
    """The view as ``principal`` may see it: without the shard's process id unless admin."""
    if _is_admin(principal) or "pid" not in view.detail:
        return view
    detail = {k: v for k, v in view.detail.items() if k != "pid"}
    return view.model_copy(update={"detail": detail})


@router.get("/robots", response_model=RobotsPublic)
def list_robots(
    principal: SupervisorOnly, db: SessionDep, redis_client: RedisDep, settings: SettingsDep
) -> RobotsPublic:
    views = [
        _robot_for(principal, v)
        for v in service.robot_views(db, redis_client, settings.heartbeat_timeout_s)
    ]
    return RobotsPublic(items=views, total=len(views), online=sum(v.online for v in views))


@router.get("/robots/{robot_id}", response_model=RobotPublic)
def get_robot(
    robot_id: str,
    principal: SupervisorOnly,
    db: SessionDep,
    redis_client: RedisDep,
    settings: SettingsDep,
) -> RobotPublic:
    for view in service.robot_views(db, redis_client, settings.heartbeat_timeout_s):
        if view.id == robot_id:
            return _robot_for(principal, view)
    raise NotFound(f"no robot with id {robot_id!r}")


@router.patch("/robots/{robot_id}", response_model=RobotPublic)
def update_robot(
    robot_id: str,
    body: RobotUpdate,
    _: AdminOnly,
    db: SessionDep,
    redis_client: RedisDep,
    settings: SettingsDep,
) -> RobotPublic:
    service.update_robot(
        db, redis_client, robot_id, maintenance=body.maintenance, allowed_tasks=body.allowed_tasks
    )
    for view in service.robot_views(db, redis_client, settings.heartbeat_timeout_s):
        if view.id == robot_id:
            return view
    raise NotFound(f"no robot with id {robot_id!r}")


@router.get("/shards", response_model=list[ShardPublic])
def list_shards(
    principal: SupervisorOnly, redis_client: RedisDep, settings: SettingsDep
) -> list[ShardPublic]:
    """Fleet shards with their robots and their last second of tick timing."""
    views = service.shard_views(redis_client, settings.heartbeat_timeout_s)
    if _is_admin(principal):
        return views
    return [v.model_copy(update={"pid": None}) for v in views]


@router.get("/tasks", response_model=list[TaskPublic])
def list_tasks(_: AnyUser, db: SessionDep) -> list[TaskPublic]:
    return [TaskPublic.model_validate(t) for t in service.list_tasks(db)]


@router.get("/tasks/{name}", response_model=TaskPublic)
def get_task(name: str, _: AnyUser, db: SessionDep) -> TaskPublic:
    return TaskPublic.model_validate(service.get_task_by_name(db, name))
