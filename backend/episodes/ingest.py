"""Turn fleet events into episode rows: the API's consumer of ``fleet:events``.

Reliability: the stream has a consumer group (``api``); an entry is acknowledged only after
the transaction that applied it commits, so an API killed mid-episode loses nothing — the
next consumer re-reads its pending entries first. Applying an event is idempotent (keyed by
episode id), so a re-delivery after a crash between commit and ack changes nothing.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import redis
from sqlalchemy import delete
from sqlalchemy.orm import Session, sessionmaker

from backend.episodes.models import Episode, EpisodeStatus, SubtaskMarker
from backend.fleet.service import ensure_robot, get_task_by_name, record_fault
from backend.kit.errors import NotFound
from backend.supervision import service as supervision
from sim_fleet import bus

log = logging.getLogger("dfactory.episodes")
# An entry unacknowledged this long is taken to belong to a dead replica [ms].
CLAIM_IDLE_MS = 30_000
CLAIM_BATCH = 100
# A claim pass stops after this many batches; the next pass goes on from the start.
MAX_CLAIM_BATCHES = 10

EpisodeListener = Callable[[str, dict[str, Any]], None]


def _utc(ts: float | None) -> dt.datetime | None:
    return None if ts is None else dt.datetime.fromtimestamp(float(ts), dt.UTC)


def _shard_of(robot_id: str) -> int:
    return int(robot_id[1:3]) if robot_id[1:3].isdigit() else 0


def _status_for(outcome: str | None) -> str:
    if outcome == "discard":
        return EpisodeStatus.discarded
    if outcome == "failure":
        return EpisodeStatus.failed
    return EpisodeStatus.finished


def _summary(storage_dir: Path, file_path: str | None, body: dict[str, Any]) -> dict[str, Any]:
    """Motion statistics (path length, speeds, idle) from the shard, else from the file."""
    summary: dict[str, Any] = {
        "success_detected": body.get("success_detected"),
        "subtasks_detected": body.get("subtasks_detected", []),
        "duration_s": body.get("duration_s"),
        "reason": body.get("reason"),
    }
    if isinstance(body.get("motion"), dict):
        # Computed by the shard from the frames it recorded: no need to read the file back.
        summary.update(body["motion"])
    elif file_path:
        from sim_fleet.episode_reader import read_episode
        from sim_fleet.episode_stats import summarize_motion

        try:
            data = read_episode(storage_dir / file_path)
            summary.update(summarize_motion(data.t_s, data.ee_pos, data.gripper).as_dict())
        except Exception as exc:  # a damaged file must not block the registry
            summary["stats_error"] = f"{type(exc).__name__}: {exc}"
    return summary


def _seed(body: dict[str, Any]) -> int | None:
    """The layout seed an event carries: ``seed`` (started, finished) or the file's metadata
    (recovered, where MCAP metadata values are strings); None when it has none."""
    value = body.get("seed", body.get("metadata", {}).get("seed"))
    return None if value in (None, "") else int(value)


def _episode(db: Session, body: dict[str, Any], episode_id: str) -> Episode:
    episode = db.get(Episode, episode_id)
    if episode is None:
        robot_id = str(body.get("robot_id") or body.get("metadata", {}).get("robot"))
        task_name = str(body.get("task") or body.get("metadata", {}).get("task"))
        ensure_robot(db, robot_id, _shard_of(robot_id))
        # Status set here, not left to the column default (applied only at the flush): the
        # event's fields are applied to a recording episode only.
        episode = Episode(
            id=episode_id,
            robot_id=robot_id,
            task_id=get_task_by_name(db, task_name).id,
            status=EpisodeStatus.recording,
            seed=0,
            summary={},
        )
        db.add(episode)
    return episode


def apply_event(db: Session, storage_dir: Path, kind: str, body: dict[str, Any]) -> str | None:
    """Apply one fleet event to the database. Returns the episode id it touched, if any.

    A ``fault`` is kept on its robot (``last_fault_at``, ``last_fault_reason``).
    """
    if kind == "fault":
        robot_id = str(body["robot_id"])
        at = _utc(body.get("at")) or dt.datetime.now(dt.UTC)
        reason = str(body.get("reason") or "fault without a reason")
        record_fault(db, robot_id, _shard_of(robot_id), at, reason)
        return None
    if kind in supervision.EVENT_KINDS:
        supervision.apply_event(db, kind, body)
        return None
    if kind not in ("episode_started", "episode_finished", "episode_recovered"):
        return None
    episode_id = str(body["episode_id"])
    episode = _episode(db, body, episode_id)
    meta = body.get("metadata", {})
    tutor = body.get("tutor_id", meta.get("tutor") or None)
    episode.tutor_id = int(tutor) if tutor not in (None, "") else None
    episode.mode = str(body.get("mode") or meta.get("mode") or "teleop")
    episode.session_id = body.get("session") or meta.get("session") or None
    episode.policy_id = str(body.get("policy_id") or meta.get("policy_id") or "")[:36] or None
    version = body.get("policy_version") or meta.get("policy_version") or ""
    episode.policy_version = str(version)[:64] if episode.policy_id else None
    seed = _seed(body)
    if kind == "episode_started":
        if episode.status == EpisodeStatus.recording:
            episode.started_at = _utc(body.get("started_at")) or episode.started_at
            episode.seed = episode.seed if seed is None else seed
        db.flush()
        return episode_id
    episode.file_path = body.get("file_path")
    episode.bytes = body.get("bytes")
    episode.sha256 = body.get("sha256")
    episode.frame_count = int(body.get("frame_count") or 0)
    episode.outcome = body.get("outcome")
    episode.status = (
        EpisodeStatus.recovered if kind == "episode_recovered" else _status_for(episode.outcome)
    )
    if seed is not None:
        episode.seed = seed
    ended = _utc(body.get("ended_at"))
    duration = body.get("duration_s")
    episode.ended_at = ended or (
        episode.started_at + dt.timedelta(seconds=float(duration)) if duration else None
    )
    episode.summary = _summary(storage_dir, episode.file_path, body)
    supervision.episode_ended(db, episode_id)
    db.execute(delete(SubtaskMarker).where(SubtaskMarker.episode_id == episode_id))
    for k, marker in enumerate(body.get("subtask_markers", [])):
        db.add(
            SubtaskMarker(
                episode_id=episode_id,
                name=marker.get("name"),
                index=int(marker.get("index", k)),
                t_s=float(marker["t_s"]),
                source="tutor",
            )
        )
    for k, marker in enumerate(body.get("subtasks_detected", [])):
        db.add(
            SubtaskMarker(
                episode_id=episode_id,
                name=marker["name"],
                index=k,
                t_s=float(marker["t_s"]),
                source="sim",
            )
        )
    db.flush()
    return episode_id


def reset_faulted_robot(client: redis.Redis, fault: dict[str, Any]) -> bool:
    """Send ``reset`` to the robot of a ``fault`` event if the registry shows it in state
    ``fault`` (a control request failed while it changed the robot). The reset ends any
    episode as a failure (reason "fault") and returns the robot to idle; the tutor keeps it.

    A failed reset is not answered with another one (that would loop); the robot stays in
    ``fault`` until its shard restarts. Returns whether a reset was sent.
    """
    robot_id = fault.get("robot_id")
    if not isinstance(robot_id, str) or fault.get("request") == "reset":
        return False
    raw = client.hget(bus.ROBOTS_KEY, robot_id)
    if raw is None or bus.decode_registry({robot_id: raw})[0].state != "fault":
        return False
    log.warning("robot %s is in fault (%s); resetting it", robot_id, fault.get("reason"))
    bus.send_control(client, robot_id, "reset", reason="fault")
    return True


class EventConsumer:
    """Background thread that applies ``fleet:events`` to the database.

    Each replica reads its own pending entries first (delivered before a crash), then new
    ones; every ``claim_idle_ms / 2`` it also claims and applies the entries other consumers
    read but left unacknowledged for ``claim_idle_ms`` (a replica that died mid-event), so
    an event is applied even when its reader dies long after this replica started.

    Args:
        client: Redis client.
        session_factory: builds DB sessions.
        storage_dir: root the event file paths are relative to.
        listener: called with (kind, body) after each committed event (e.g. to tell the
            tutor's socket); its failures are logged, never retried.
        claim_idle_ms: how long an entry stays unacknowledged before it is claimed [ms].
    """

    def __init__(
        self,
        client: redis.Redis,
        session_factory: sessionmaker[Session],
        storage_dir: Path,
        listener: EpisodeListener | None = None,
        *,
        claim_idle_ms: int = CLAIM_IDLE_MS,
    ) -> None:
        self.client = client
        self.session_factory = session_factory
        self.storage_dir = Path(storage_dir)
        self.listener = listener
        self.claim_idle_ms = claim_idle_ms
        self.consumer = f"{socket.gethostname()}-{os.getpid()}"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fleet-events", daemon=True)

    def start(self) -> None:
        try:
            self.client.xgroup_create(bus.EVENTS_STREAM, bus.EVENTS_GROUP, id="0", mkstream=True)
        except redis.ResponseError as exc:
            if "BUSYGROUP" not in str(exc):
                raise
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        backlog = True  # first our own pending entries (delivered before a crash), then new
        next_claim_s = 0.0
        while not self._stop.is_set():
            try:
                if time.monotonic() >= next_claim_s:
                    next_claim_s = time.monotonic() + self.claim_idle_ms / 2000.0
                    self._claim_abandoned()
                if backlog:
                    backlog = self._consume("0", block_ms=None)
                else:
                    self._consume(">", block_ms=200)
            except redis.RedisError as exc:
                log.warning("fleet events unavailable: %s", exc)
                self._stop.wait(1.0)
            except Exception:
                log.exception("applying fleet events failed; retrying")
                self._stop.wait(1.0)
                backlog = True

    def _claim_abandoned(self) -> None:
        """Take over and apply the entries other consumers read but never acknowledged."""
        cursor: Any = "0-0"
        for _ in range(MAX_CLAIM_BATCHES):
            reply: Any = self.client.xautoclaim(
                bus.EVENTS_STREAM,
                bus.EVENTS_GROUP,
                self.consumer,
                self.claim_idle_ms,
                start_id=cursor,
                count=CLAIM_BATCH,
            )
            cursor, entries = reply[0], reply[1]
            if entries:
                log.warning("applying %d fleet events another consumer left", len(entries))
                self._apply(entries)
            if cursor in (b"0-0", "0-0"):
                return

    def _consume(self, from_id: str, block_ms: int | None) -> bool:
        """Read and apply one batch. Returns whether the batch was non-empty."""
        replies: Any = self.client.xreadgroup(
            bus.EVENTS_GROUP,
            self.consumer,
            {bus.EVENTS_STREAM: from_id},
            count=50,
            block=block_ms,
        )
        entries = replies[0][1] if replies else []
        self._apply(entries)
        return bool(entries)

    def _apply(self, entries: list[tuple[Any, Any]]) -> None:
        """Apply each entry in its own transaction, then acknowledge it."""
        for entry_id, fields in entries:
            if not fields:  # pending entry that was trimmed from the stream
                self.client.xack(bus.EVENTS_STREAM, bus.EVENTS_GROUP, entry_id)
                continue
            kind, body = bus.decode_event(fields)
            with self.session_factory() as db:
                try:
                    apply_event(db, self.storage_dir, kind, body)
                    db.commit()
                except NotFound as exc:
                    db.rollback()
                    log.error("dropping fleet event %s %s: %s", kind, entry_id, exc.message)
            self.client.xack(bus.EVENTS_STREAM, bus.EVENTS_GROUP, entry_id)
            if kind == "fault":
                reset_faulted_robot(self.client, body)
            if self.listener is not None:
                try:
                    self.listener(kind, body)
                except Exception:
                    log.exception("episode listener failed")
