"""Fleet endpoints: robots (live view, admin settings) and the task catalog."""

from __future__ import annotations

from fastapi import APIRouter

from backend.auth.dependencies import AdminOnly, AnyUser, Staff
from backend.dependencies import RedisDep, SessionDep, SettingsDep
from backend.fleet import service
from backend.fleet.schemas import (
    RobotPublic,
    RobotsPublic,
    RobotUpdate,
    ShardPublic,
    TaskPublic,
)
from backend.kit.errors import NotFound

router = APIRouter(prefix="/api", tags=["fleet"])


@router.get("/robots", response_model=RobotsPublic)
def list_robots(
    _: Staff, db: SessionDep, redis_client: RedisDep, settings: SettingsDep
) -> RobotsPublic:
    views = service.robot_views(db, redis_client, settings.heartbeat_timeout_s)
    return RobotsPublic(items=views, total=len(views), online=sum(v.online for v in views))


@router.get("/robots/{robot_id}", response_model=RobotPublic)
def get_robot(
    robot_id: str, _: Staff, db: SessionDep, redis_client: RedisDep, settings: SettingsDep
) -> RobotPublic:
    for view in service.robot_views(db, redis_client, settings.heartbeat_timeout_s):
        if view.id == robot_id:
            return view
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
def list_shards(_: Staff, redis_client: RedisDep, settings: SettingsDep) -> list[ShardPublic]:
    """Fleet shards with their robots and their last second of tick timing."""
    return service.shard_views(redis_client, settings.heartbeat_timeout_s)


@router.get("/tasks", response_model=list[TaskPublic])
def list_tasks(_: AnyUser, db: SessionDep) -> list[TaskPublic]:
    return [TaskPublic.model_validate(t) for t in service.list_tasks(db)]


@router.get("/tasks/{name}", response_model=TaskPublic)
def get_task(name: str, _: AnyUser, db: SessionDep) -> TaskPublic:
    return TaskPublic.model_validate(service.get_task_by_name(db, name))
