"""Deploying policies on the fleet: choosing robots, the deployment table, undeploying.

A deploy picks robots that are online, idle, held by no tutor and by no other deployment,
not in maintenance and allowed the task; writes their ``fleet:deployments`` entries (all or
none, `sim_fleet.pilot.deployments.add`) and sends each ``load_policy`` through its control
stream: the shard then records policy episodes by itself, and a policy runner
(``dfactory pilot``) claims the robot and drives it. An undeploy deletes the entries and
sends ``release``: the episode in progress ends (a failure, "undeployed") and the robot is
idle for the tutors' queue again.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import time
import uuid
from pathlib import Path

import orjson
import redis
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.fleet.models import Robot, Task
from backend.policies import schemas as s
from backend.policies.models import Policy, PolicyStatus
from backend.policies.service import MODEL_FILES, checkpoint_dir
from backend.queue.models import SessionStatus, TeleopSession
from kit.errors import Conflict, InvalidInput, NotFound
from sim_fleet import bus
from sim_fleet.pilot import deployments
from sim_fleet.pilot.deployments import Deployment

VERSION_CHARS = 12


def checkpoint_version(folder: Path) -> str:
    """A digest of the checkpoint's config.json and weights: which exact files ran."""
    digest = hashlib.sha256()
    for name in ("config.json", *MODEL_FILES):
        path = folder / name
        if path.is_file():
            digest.update(name.encode())
            with path.open("rb") as file:
                for block in iter(lambda: file.read(1 << 20), b""):
                    digest.update(block)
    return digest.hexdigest()[:VERSION_CHARS]


def _task_for(db: Session, policy: Policy, wanted: str | None) -> str:
    """The task to run: the policy's own, or one its feature layout was trained on."""
    own = db.get(Task, policy.task_id)
    own_name = own.name if own is not None else ""
    if wanted is None or wanted == own_name:
        return own_name
    trained = (policy.config.get("features") or {}).get("tasks") or [own_name]
    if wanted not in trained:
        raise InvalidInput(
            f"policy {policy.id} was not trained on task {wanted!r}",
            detail={"expected": sorted(str(t) for t in trained)},
        )
    return wanted


def _refusal(
    entry: bus.RegistryEntry | None, robot: Robot | None, task: str, now: float, timeout_s: float
) -> str | None:
    """Why a robot cannot take a policy now (None: it can)."""
    if entry is None or not entry.online(now, timeout_s):
        return "offline"
    if entry.extra.get("mode") == "policy":
        return "deployed already"
    if entry.state != "idle" or entry.extra.get("session"):
        return f"busy ({entry.state})"
    if robot is not None and robot.maintenance:
        return "in maintenance"
    if robot is not None and robot.allowed_tasks and task not in robot.allowed_tasks:
        return f"not allowed task {task}"
    return None


def deploy(
    db: Session,
    client: redis.Redis,
    storage_dir: Path,
    policy: Policy,
    body: s.DeployRequest,
    heartbeat_timeout_s: float,
) -> s.DeployResult:
    """Deploy ``policy`` on the robots of ``body`` (module docstring); changes nothing when
    refused.

    Raises:
        Conflict: the policy is retired, a named robot cannot take it (each with its reason),
            or fewer idle robots than ``count``.
        NotFound: a named robot is not in the fleet; the policy's files are missing.
        InvalidInput: a task the policy was not trained on.
    """
    policy_id = policy.id
    if policy.status == PolicyStatus.retired:
        raise Conflict(f"policy {policy.id} is retired", detail={"expected": [PolicyStatus.active]})
    task = _task_for(db, policy, body.task)
    folder = checkpoint_dir(storage_dir, policy)
    now = time.time()
    live = {e.robot_id: e for e in bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))}
    rows = {r.id: r for r in db.scalars(select(Robot))}
    taken = set(deployments.read_all(client))
    taken |= set(
        db.scalars(
            select(TeleopSession.robot_id).where(TeleopSession.status == SessionStatus.active)
        )
    )

    def refusal(rid: str) -> str | None:
        if rid in taken:
            return "busy (held by a tutor or a deployment)"
        return _refusal(live.get(rid), rows.get(rid), task, now, heartbeat_timeout_s)

    if body.robots is not None:
        named = sorted(set(body.robots))
        unknown = [r for r in named if r not in live and r not in rows]
        if unknown:
            raise NotFound(f"no robot with id {unknown[0]!r}", detail={"unknown": unknown})
        refused = {r: why for r in named if (why := refusal(r)) is not None}
        if refused:
            raise Conflict(
                f"{len(refused)} of the robots cannot take a policy now",
                detail={"refused": refused, "expected": "idle robots that no tutor holds"},
            )
        chosen = named
    else:
        assert body.count is not None
        free = [r for r in sorted(live) if refusal(r) is None]
        if len(free) < body.count:
            raise Conflict(
                f"{body.count} robots wanted but {len(free)} are free for task {task}",
                detail={"free": len(free), "expected": f"count <= {len(free)}"},
            )
        chosen = free[: body.count]
    version = checkpoint_version(folder)
    relpath = folder.relative_to(storage_dir.resolve()).as_posix()
    entries = {
        rid: Deployment(
            policy_id=policy.id,
            version=version,
            task=task,
            checkpoint_path=relpath,
            # 36 characters, as every session id column holds (a uuid's text): PostgreSQL
            # refuses a longer one, and the policy's episodes would never be registered.
            session=f"pilot-{uuid.uuid4().hex[:30]}",
            deployed_at=now,
        )
        for rid in chosen
    }
    clash = deployments.add(client, entries)
    if clash is not None:
        raise Conflict(
            f"robot {clash} was deployed meanwhile", detail={"refused": {clash: "deployed"}}
        )
    # The queue's matcher may have committed a tutor's session on one of these robots since
    # they were read above; it checks the deployments after committing, this checks the
    # sessions after writing, so one of the two always backs off (backend/queue/matcher.py).
    db.rollback()  # nothing written here: a new transaction sees the sessions committed since
    assigned = sorted(
        db.scalars(
            select(TeleopSession.robot_id).where(
                TeleopSession.status == SessionStatus.active, TeleopSession.robot_id.in_(chosen)
            )
        )
    )
    if assigned:
        client.hdel(deployments.DEPLOYMENTS_KEY, *chosen)
        raise Conflict(
            f"robot {assigned[0]} was given to a tutor meanwhile",
            detail={"refused": {rid: "held by a tutor" for rid in assigned}},
        )
    for rid, entry in entries.items():
        bus.send_control(
            client,
            rid,
            "load_policy",
            policy_id=policy_id,
            version=version,
            task=task,
            session=entry.session,
        )
    return s.DeployResult(policy_id=policy_id, version=version, task=task, robots=chosen)


def undeploy(client: redis.Redis, body: s.UndeployRequest) -> s.UndeployResult:
    """Give the robots back to the tutors (module docstring).

    Raises:
        Conflict: one of the robots is not deployed (nothing changed).
    """
    robots = sorted(set(body.robots))
    current = client.hmget(deployments.DEPLOYMENTS_KEY, robots)
    missing = [r for r, raw in zip(robots, current, strict=True) if raw is None]
    if missing:
        raise Conflict(
            f"{len(missing)} of the robots are not deployed",
            detail={"not_deployed": missing, "expected": "deployed robot ids"},
        )
    client.hdel(deployments.DEPLOYMENTS_KEY, *robots)
    for rid in robots:
        bus.send_control(client, rid, "release", reason="undeployed")
    return s.UndeployResult(robots=robots)


def list_deployments(client: redis.Redis) -> s.DeploymentsPublic:
    """The deployment table and the runners' stats."""
    now = time.time()
    items = [
        s.DeploymentPublic(
            robot_id=rid,
            policy_id=d.policy_id,
            version=d.version,
            task=d.task,
            runner=d.runner if d.held(now) else None,
            lease_s=round(d.lease_until - now, 3) if d.held(now) else None,
            deployed_at=dt.datetime.fromtimestamp(d.deployed_at, dt.UTC),
        )
        for rid, d in sorted(deployments.read_all(client).items())
    ]
    pilots = []
    for key, raw in client.hgetall(deployments.PILOTS_KEY).items():  # type: ignore[union-attr]
        stats = orjson.loads(raw)
        age_s = max(0.0, now - float(stats.get("heartbeat_at", 0.0)))
        pilots.append(
            s.PilotPublic(
                runner=key.decode() if isinstance(key, bytes) else str(key),
                online=age_s <= deployments.PILOT_TIMEOUT_S,
                robots=int(stats.get("robots", 0)),
                heartbeat_age_s=round(age_s, 3),
                stats={
                    k: float(v)
                    for k, v in stats.items()
                    if isinstance(v, int | float) and not isinstance(v, bool)
                },
            )
        )
    return s.DeploymentsPublic(items=items, pilots=sorted(pilots, key=lambda p: p.runner))
