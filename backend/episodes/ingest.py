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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import redis
from sqlalchemy import delete
from sqlalchemy.orm import Session, sessionmaker

from backend.episodes.models import Episode, EpisodeStatus, SubtaskMarker
from backend.fleet.service import ensure_robot, get_task_by_name
from backend.kit.errors import NotFound
from sim_fleet import bus

log = logging.getLogger("dfactory.episodes")
CLAIM_IDLE_MS = 30_000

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


def _episode(db: Session, body: dict[str, Any], episode_id: str) -> Episode:
    episode = db.get(Episode, episode_id)
    if episode is None:
        robot_id = str(body.get("robot_id") or body.get("metadata", {}).get("robot"))
        task_name = str(body.get("task") or body.get("metadata", {}).get("task"))
        ensure_robot(db, robot_id, _shard_of(robot_id))
        episode = Episode(
            id=episode_id,
            robot_id=robot_id,
            task_id=get_task_by_name(db, task_name).id,
            summary={},
        )
        db.add(episode)
    return episode


def apply_event(db: Session, storage_dir: Path, kind: str, body: dict[str, Any]) -> str | None:
    """Apply one fleet event to the database. Returns the episode id it touched, if any."""
    if kind not in ("episode_started", "episode_finished", "episode_recovered"):
        return None
    episode_id = str(body["episode_id"])
    episode = _episode(db, body, episode_id)
    meta = body.get("metadata", {})
    tutor = body.get("tutor_id", meta.get("tutor") or None)
    episode.tutor_id = int(tutor) if tutor not in (None, "") else None
    episode.mode = str(body.get("mode") or meta.get("mode") or "teleop")
    episode.session_id = body.get("session") or meta.get("session") or None
    if kind == "episode_started":
        if episode.status == EpisodeStatus.recording:
            episode.started_at = _utc(body.get("started_at")) or episode.started_at
            episode.seed = int(body.get("seed", 0))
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
    episode.seed = int(meta.get("seed", episode.seed or 0))
    ended = _utc(body.get("ended_at"))
    duration = body.get("duration_s")
    episode.ended_at = ended or (
        episode.started_at + dt.timedelta(seconds=float(duration)) if duration else None
    )
    episode.summary = _summary(storage_dir, episode.file_path, body)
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


class EventConsumer:
    """Background thread that applies ``fleet:events`` to the database.

    Args:
        client: Redis client.
        session_factory: builds DB sessions.
        storage_dir: root the event file paths are relative to.
        listener: called with (kind, body) after each committed event (e.g. to tell the
            tutor's socket); its failures are logged, never retried.
    """

    def __init__(
        self,
        client: redis.Redis,
        session_factory: sessionmaker[Session],
        storage_dir: Path,
        listener: EpisodeListener | None = None,
    ) -> None:
        self.client = client
        self.session_factory = session_factory
        self.storage_dir = Path(storage_dir)
        self.listener = listener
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
        while not self._stop.is_set():
            try:
                if backlog:
                    backlog = self._consume("0", block_ms=None)
                    self._claim_abandoned()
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
        """Take over entries a dead API replica read but never acknowledged."""
        self.client.xautoclaim(
            bus.EVENTS_STREAM, bus.EVENTS_GROUP, self.consumer, CLAIM_IDLE_MS, count=100
        )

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
            if self.listener is not None:
                try:
                    self.listener(kind, body)
                except Exception:
                    log.exception("episode listener failed")
        return bool(entries)
