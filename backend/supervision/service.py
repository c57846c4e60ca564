"""Supervision rules: needs-help alarms, takeover and hand-back of policy robots.

A takeover (`take_over`) is allowed on a robot running a policy episode that no one holds:
it opens a teleop session for the supervisor on the robot (the database's one active
session per robot refuses a second supervisor, even two requests at the same instant) and
an intervention row; once committed, the deployment's ``paused_by`` is set (the runner
stops commanding the robot and keeps its lease), the shard is told to hold the robot and
take the supervisor's commands (``takeover``: an intervention start event in the episode
file) and the supervisor's teleop socket is told it has the robot. The hand-back
(`hand_back`) ends the session and the intervention, sends ``handback`` (resume: the
runner drives on from the corrected state; end: the episode ends with the supervisor's
outcome) and clears ``paused_by``.
"""

from __future__ import annotations

import datetime as dt
import time
import uuid
from typing import Any

import redis
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.auth.models import Role, User
from backend.db import utcnow
from backend.dependencies import on_commit
from backend.fleet.service import ensure_robot, get_task_by_name
from backend.queue import service as queue_service
from backend.queue import signals
from backend.queue.models import SessionStatus, TeleopSession
from backend.supervision import schemas as s
from backend.supervision.models import Alarm, Intervention
from kit.errors import Conflict, Forbidden, NotFound
from sim_fleet import bus, contract
from sim_fleet.pilot import deployments

# Fleet events this domain applies (`backend.episodes.ingest`).
EVENT_KINDS = ("needs_help", "intervention")
# Robot states in which a policy episode can be taken over.
TAKEOVER_STATES = ("policy", "hold")


def _utc(ts: Any) -> dt.datetime:
    return dt.datetime.fromtimestamp(float(ts), dt.UTC) if ts else utcnow()


def _shard_of(robot_id: str) -> int:
    return int(robot_id[1:3]) if robot_id[1:3].isdigit() else 0


def apply_event(db: Session, event: contract.NeedsHelp | contract.Intervention) -> None:
    """Apply a ``needs_help`` (a new alarm, once per episode and reason) or an
    ``intervention`` event (its episode time on the intervention row of its session)."""
    if isinstance(event, contract.NeedsHelp):
        episode_id, reason = event.episode_id, (event.reason or "unknown")[:32]
        if db.scalar(
            select(Alarm.id).where(Alarm.episode_id == episode_id, Alarm.reason == reason)
        ):
            return  # a re-delivered event
        ensure_robot(db, event.robot_id, _shard_of(event.robot_id))
        detail = event.detail
        db.add(
            Alarm(
                robot_id=event.robot_id,
                episode_id=episode_id,
                reason=reason,
                detail=detail if isinstance(detail, dict) else {"text": str(detail or "")},
                urgency=event.urgency,
                t_s=event.t_s,
                raised_at=_utc(event.at),
            )
        )
    else:
        row = db.scalar(select(Intervention).where(Intervention.session_id == event.session))
        if row is None:
            return
        if event.phase == "start":
            row.start_t_s = event.t_s
        else:
            row.end_t_s = event.t_s
    db.flush()


def episode_ended(db: Session, episode_id: str) -> None:
    """Resolve the open alarms of an episode that ended (no one took it over)."""
    for alarm in db.scalars(
        select(Alarm).where(Alarm.episode_id == episode_id, Alarm.resolved_at.is_(None))
    ):
        alarm.resolved_at, alarm.resolution = utcnow(), "episode ended"
    db.flush()


def list_alerts(db: Session, open_only: bool, limit: int) -> s.AlertsPublic:
    """Alerts, most urgent first, then oldest first (the one waiting longest)."""
    query = select(Alarm)
    if open_only:
        query = query.where(Alarm.resolved_at.is_(None))
    rows = list(
        db.scalars(query.order_by(Alarm.urgency.desc(), Alarm.raised_at, Alarm.id).limit(limit))
    )
    return s.AlertsPublic(items=[s.AlertPublic.model_validate(r) for r in rows], total=len(rows))


def list_interventions(
    db: Session, episode_id: str | None, robot_id: str | None, limit: int
) -> s.InterventionsPublic:
    """Interventions, newest first."""
    query = select(Intervention)
    if episode_id is not None:
        query = query.where(Intervention.episode_id == episode_id)
    if robot_id is not None:
        query = query.where(Intervention.robot_id == robot_id)
    rows = list(db.scalars(query.order_by(Intervention.id.desc()).limit(limit)))
    return s.InterventionsPublic(
        items=[s.InterventionPublic.model_validate(r) for r in rows], total=len(rows)
    )


def supervised_robots(
    db: Session, client: redis.Redis, heartbeat_timeout_s: float
) -> s.SupervisedRobotsPublic:
    """The deployed robots with their live state and progress and their most urgent alert."""
    now = time.time()
    live = {e.robot_id: e for e in bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))}
    table = deployments.read_all(client)
    alerts: dict[str, Alarm] = {}
    for alarm in db.scalars(
        select(Alarm)
        .where(Alarm.resolved_at.is_(None), Alarm.robot_id.in_(list(table)))
        .order_by(Alarm.urgency.desc(), Alarm.raised_at)
    ):
        alerts.setdefault(alarm.robot_id, alarm)
    items = []
    for rid, deployment in sorted(table.items()):
        entry = live.get(rid)
        online = entry is not None and entry.online(now, heartbeat_timeout_s)
        extra = entry.extra if entry is not None else {}
        top = alerts.get(rid)
        items.append(
            s.SupervisedRobot(
                robot_id=rid,
                online=online,
                state=entry.state if entry is not None and online else "offline",
                task=deployment.task,
                policy_id=deployment.policy_id,
                version=deployment.version,
                episode_id=extra.get("episode_id"),
                episode_t_s=extra.get("episode_t_s"),
                subtasks_done=extra.get("subtasks_done"),
                subtasks_total=extra.get("subtasks_total"),
                runner=deployment.runner if deployment.held(now) else None,
                taken_over_by=deployment.paused_by,
                alert=s.AlertPublic.model_validate(top) if top is not None else None,
            )
        )
    return s.SupervisedRobotsPublic(items=items, total=len(items))


def _registry_entry(client: redis.Redis, robot_id: str) -> bus.RegistryEntry | None:
    raw = client.hget(bus.ROBOTS_KEY, robot_id)
    if raw is None:
        return None
    return bus.decode_registry({robot_id.encode(): raw})[0]


def _deployment(client: redis.Redis, robot_id: str) -> deployments.Deployment | None:
    raw = client.hget(deployments.DEPLOYMENTS_KEY, robot_id)
    return None if raw is None else deployments.Deployment.decode(raw)  # type: ignore[arg-type]


def take_over(
    db: Session,
    client: redis.Redis,
    robot_id: str,
    supervisor: User,
    body: s.TakeoverRequest,
    heartbeat_timeout_s: float,
) -> s.TakeoverResult:
    """Take a policy robot over (module docstring).

    Raises:
        NotFound: no such robot, or no such alarm on it.
        Conflict: the robot runs no policy episode now, another supervisor holds it, or the
            supervisor already drives another robot.
    """
    entry = _registry_entry(client, robot_id)
    deployment = _deployment(client, robot_id)
    if entry is None and deployment is None:
        raise NotFound(f"no robot with id {robot_id!r}")
    if deployment is None:
        raise Conflict(
            f"robot {robot_id} runs no policy; only deployed robots are taken over",
            detail={"expected": "a robot of GET /api/deployments"},
        )
    holder = db.scalar(
        select(TeleopSession).where(
            TeleopSession.robot_id == robot_id, TeleopSession.status == SessionStatus.active
        )
    )
    if holder is not None or deployment.paused_by is not None:
        raise Conflict(
            f"robot {robot_id} is held by another supervisor",
            detail={"held_by": holder.user_id if holder else deployment.paused_by},
        )
    episode_id = entry.extra.get("episode_id") if entry is not None else None
    if (
        entry is None
        or not entry.online(time.time(), heartbeat_timeout_s)
        or entry.state not in TAKEOVER_STATES
        or not episode_id
    ):
        state = "offline" if entry is None else entry.state
        raise Conflict(
            f"robot {robot_id} is between policy episodes ({state}); try again in a moment",
            detail={"state": state, "expected": list(TAKEOVER_STATES)},
        )
    own = queue_service.active_session(db, supervisor.id)
    if own is not None:
        raise Conflict(
            f"you already drive robot {own.robot_id}; hand it back first",
            detail={"robot_id": own.robot_id},
        )
    alarm = None
    if body.alarm_id is not None:
        alarm = db.get(Alarm, body.alarm_id)
        if alarm is None or alarm.robot_id != robot_id:
            raise NotFound(f"no alert {body.alarm_id} on robot {robot_id}")
    task = get_task_by_name(db, deployment.task)
    ensure_robot(db, robot_id, entry.shard)
    session_id = uuid.uuid4().hex
    reason = body.reason or (alarm.reason if alarm is not None else "supervisor")
    intervention = Intervention(
        episode_id=str(episode_id),
        robot_id=robot_id,
        supervisor_id=supervisor.id,
        session_id=session_id,
        alarm_id=alarm.id if alarm is not None else None,
        reason=reason,
    )
    try:
        # The one-active-session-per-robot index decides between two supervisors.
        with db.begin_nested():
            db.add(
                TeleopSession(
                    id=session_id, user_id=supervisor.id, robot_id=robot_id, task_id=task.id
                )
            )
            db.add(intervention)
            db.flush()
    except IntegrityError:
        raise Conflict(
            f"robot {robot_id} was taken over by another supervisor meanwhile",
            detail={"expected": "a robot no one holds"},
        ) from None
    if alarm is not None and alarm.resolved_at is None:
        alarm.resolved_at, alarm.resolved_by = utcnow(), supervisor.id
        alarm.resolution = "taken over"
    db.flush()
    assigned = {
        "type": "assigned",
        "session": session_id,
        "robot_id": robot_id,
        "task": task.name,
        "instructions": task.instructions,
        "subtasks": list(task.subtasks),
        "supervised": True,
    }
    supervisor_id = supervisor.id

    def announce() -> None:
        deployments.set_paused(client, robot_id, supervisor_id)
        bus.send_control(
            client,
            robot_id,
            "takeover",
            session=session_id,
            supervisor_id=supervisor_id,
            reason=reason,
            alarm_id=body.alarm_id,
        )
        signals.notify_user(client, supervisor_id, assigned)

    on_commit(db, announce)
    return s.TakeoverResult(
        robot_id=robot_id,
        episode_id=str(episode_id),
        task=task.name,
        session_id=session_id,
        intervention_id=intervention.id,
    )


def hand_back(
    db: Session, client: redis.Redis, robot_id: str, user: User, body: s.HandbackRequest
) -> s.InterventionPublic:
    """Hand a taken-over robot back (module docstring).

    Raises:
        Conflict: no one has taken the robot over.
        Forbidden: another supervisor holds it (an admin may hand any robot back).
    """
    row = db.scalar(
        select(Intervention).where(
            Intervention.robot_id == robot_id, Intervention.ended_at.is_(None)
        )
    )
    if row is None:
        raise Conflict(
            f"robot {robot_id} is not taken over",
            detail={"expected": "a robot taken over with POST /api/robots/{id}/takeover"},
        )
    if row.supervisor_id != user.id and Role.admin.value not in user.roles:
        raise Forbidden(
            f"robot {robot_id} is held by another supervisor",
            detail={"held_by": row.supervisor_id},
        )
    row.ended_at, row.action = utcnow(), body.action
    session = db.get(TeleopSession, row.session_id)
    if session is not None and session.status == SessionStatus.active:
        queue_service.end_session(db, session, f"handed back ({body.action})")
    db.flush()
    session_id, holder = row.session_id, row.supervisor_id

    def announce() -> None:
        bus.send_control(
            client,
            robot_id,
            "handback",
            session=session_id,
            action=body.action,
            outcome=body.outcome,
        )
        deployments.set_paused(client, robot_id, None)
        if holder is not None:
            signals.notify_user(
                client, holder, {"type": "released", "reason": f"handed back ({body.action})"}
            )

    on_commit(db, announce)
    return s.InterventionPublic.model_validate(row)
