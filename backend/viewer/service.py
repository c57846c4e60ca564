"""Who may open which robot's 3D view, and which viewer process serves it.

The assigned tutor drives (their page sends the commands; the viewer relays their gizmo
drags to that page); supervisors and admins watch any robot read-only. Everyone else is
refused, and tutors learn nothing about robots other than their own.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import redis
from sqlalchemy.orm import Session

from backend.auth.models import Role, User
from backend.queue import service as queue_service
from kit.errors import Forbidden, NotFound
from sim_fleet import bus
from viewer import registry
from viewer.tickets import Mode

WATCH_ROLES = frozenset({Role.supervisor.value, Role.admin.value})
DRIVE_ROLES = frozenset({Role.tutor.value, Role.admin.value})


@dataclass(frozen=True)
class Access:
    robot_id: str
    shard: int
    mode: Mode


def robot_shard(client: redis.Redis, robot_id: str) -> int:
    """The shard a registered robot runs on.

    Raises:
        NotFound: no robot with that id is registered.
    """
    raw = client.hget(bus.ROBOTS_KEY, robot_id)
    if raw is None:
        raise NotFound(f"no robot with id {robot_id!r} is registered")
    return bus.decode_registry({robot_id: raw})[0].shard


def view_access(db: Session, client: redis.Redis, user: User, robot_id: str) -> Access:
    """How ``user`` may view ``robot_id``.

    Whether the robot exists is only looked up for its own tutor and for watchers, so anyone
    else gets the same refusal for a robot that does not exist as for another's robot.

    Raises:
        NotFound: the robot is not registered (its tutor, supervisors and admins).
        Forbidden: the user neither drives this robot nor supervises.
    """
    roles = set(user.roles)
    session = queue_service.active_session(db, user.id)
    if session is not None and session.robot_id == robot_id and roles & DRIVE_ROLES:
        return Access(robot_id, robot_shard(client, robot_id), "drive")
    if roles & WATCH_ROLES:
        return Access(robot_id, robot_shard(client, robot_id), "watch")
    raise Forbidden(
        "only the tutor assigned to this robot, supervisors and admins may view it",
        detail={"your_robot": session.robot_id if session is not None else None},
    )


def viewer_for(client: redis.Redis, shard: int) -> registry.ViewerEntry | None:
    """The live viewer process with the fewest views that serves ``shard``."""
    entries = registry.decode_registry(client.hgetall(registry.REGISTRY_KEY))
    return registry.pick_viewer(entries, shard, time.time())
