"""Fleet rules: the robot view merges the live Redis registry with admin settings in SQL."""

from __future__ import annotations

import datetime as dt
import time

import orjson
import redis
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.fleet.models import FAULT_REASON_CHARS, Robot, Task
from backend.fleet.schemas import RobotFault, RobotPublic, ShardPublic
from kit.errors import InvalidInput, NotFound
from sim_fleet import bus


def list_tasks(db: Session) -> list[Task]:
    return list(db.scalars(select(Task).order_by(Task.name)))


def get_task_by_name(db: Session, name: str) -> Task:
    task = db.scalar(select(Task).where(Task.name == name))
    if task is None:
        names = [t.name for t in list_tasks(db)]
        raise NotFound(f"no task named {name!r}", detail={"expected": names})
    return task


def ensure_robot(db: Session, robot_id: str, shard: int) -> Robot:
    robot = db.get(Robot, robot_id)
    if robot is None:
        robot = Robot(id=robot_id, shard=shard, allowed_tasks=[])
        db.add(robot)
        db.flush()
    return robot


def record_fault(db: Session, robot_id: str, shard: int, at: dt.datetime, reason: str) -> Robot:
    """Keep a shard's ``fault`` for the robot; an older one than the one kept is ignored
    (events can be delivered again, out of order)."""
    robot = ensure_robot(db, robot_id, shard)
    if robot.last_fault_at is None or at >= robot.last_fault_at:
        robot.last_fault_at, robot.last_fault_reason = at, reason[:FAULT_REASON_CHARS]
        db.flush()
    return robot


def robots_online(client: redis.Redis, heartbeat_timeout_s: float) -> int:
    """How many robots have a heartbeat younger than the timeout."""
    now = time.time()
    entries = bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))
    return sum(e.online(now, heartbeat_timeout_s) for e in entries)


def shard_views(client: redis.Redis, heartbeat_timeout_s: float) -> list[ShardPublic]:
    """Every shard in ``fleet:shards``, by number, with its last second of tick timing."""
    now = time.time()
    views = []
    for raw in client.hgetall(bus.SHARDS_KEY).values():  # type: ignore[union-attr]
        status = orjson.loads(raw)
        age_s = max(0.0, now - float(status.get("heartbeat_at", 0.0)))
        views.append(
            ShardPublic(
                shard=int(status["shard"]),
                online=age_s <= heartbeat_timeout_s,
                pid=status.get("pid"),
                robots=int(status.get("robots", 0)),
                driven=int(status.get("driven", 0)),
                heartbeat_age_s=round(age_s, 3),
                ticks=int(status.get("ticks", 0)),
                real_time_factor=status.get("real_time_factor"),
                timing_ms={
                    k.removesuffix("_ms"): float(v) for k, v in status.items() if k.endswith("_ms")
                },
            )
        )
    return sorted(views, key=lambda v: v.shard)


def _last_fault(row: Robot | None) -> RobotFault | None:
    if row is None or row.last_fault_at is None:
        return None
    return RobotFault(at=row.last_fault_at, reason=row.last_fault_reason or "")


def robot_views(db: Session, client: redis.Redis, heartbeat_timeout_s: float) -> list[RobotPublic]:
    """Every robot known to the registry or the database, with its live state."""
    now = time.time()
    live = {e.robot_id: e for e in bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))}
    rows = {r.id: r for r in db.scalars(select(Robot))}
    views = []
    for rid in sorted(set(live) | set(rows)):
        entry, row = live.get(rid), rows.get(rid)
        online = entry is not None and entry.online(now, heartbeat_timeout_s)
        views.append(
            RobotPublic(
                id=rid,
                shard=entry.shard if entry else (row.shard if row else 0),
                online=online,
                state=entry.state if (entry and online) else "offline",
                task=entry.task if entry else None,
                maintenance=row.maintenance if row else False,
                allowed_tasks=list(row.allowed_tasks) if row else [],
                heartbeat_age_s=round(now - entry.heartbeat_at, 3) if entry else None,
                detail=entry.extra if entry else {},
                last_fault=_last_fault(row),
            )
        )
    return views


def update_robot(
    db: Session,
    client: redis.Redis,
    robot_id: str,
    *,
    maintenance: bool | None,
    allowed_tasks: list[str] | None,
) -> Robot:
    known = client.hexists(bus.ROBOTS_KEY, robot_id) or db.get(Robot, robot_id) is not None
    if not known:
        raise NotFound(f"no robot with id {robot_id!r}")
    shard = int(robot_id[1:3]) if robot_id.startswith("s") and robot_id[1:3].isdigit() else 0
    robot = ensure_robot(db, robot_id, shard)
    if allowed_tasks is not None:
        names = {t.name for t in list_tasks(db)}
        unknown = sorted(set(allowed_tasks) - names)
        if unknown:
            raise InvalidInput(f"unknown task(s) {unknown}", detail={"expected": sorted(names)})
        robot.allowed_tasks = sorted(set(allowed_tasks))
    if maintenance is not None:
        robot.maintenance = maintenance
    db.flush()
    return robot
