"""Turn fleet events into episode rows: the API's consumer of ``fleet:events``.

Reliability: the stream has a consumer group (``api``); an entry is acknowledged only after
the transaction that applied it commits, so an API killed mid-episode loses nothing — the
next consumer re-reads its pending entries first. Applying an event is idempotent (keyed by
episode id), so a re-delivery after a crash between commit and ack changes nothing.

Entries are parsed with the bus contract (`sim_fleet.contract`): one that does not follow it
is logged, counted (`EventConsumer.malformed`) and acknowledged without effect, so a bad
entry never holds up the ones behind it.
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

import orjson
import redis
from sqlalchemy import delete
from sqlalchemy.exc import DataError, IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from backend.episodes.models import Episode, EpisodeStatus, SubtaskMarker
from backend.fleet.service import ensure_robot, get_task_by_name, record_fault
from backend.supervision import service as supervision
from kit.errors import NotFound
from sim_fleet import bus, contract

log = logging.getLogger("dfactory.episodes")
# An entry unacknowledged this long is taken to belong to a dead replica [ms].
CLAIM_IDLE_MS = 30_000
CLAIM_BATCH = 100
# A claim pass stops after this many batches; the next pass goes on from the start.
MAX_CLAIM_BATCHES = 10
# An event the database refuses for what it says (a constraint, a value too long) fails the
# same way every time: after this many tries it goes to the dead-letter stream, so the
# events behind it are not held up (a database that is down is retried for ever instead).
MAX_REFUSED_ATTEMPTS = 3
DEAD_LETTER_STREAM = "fleet:events:dead"
DEAD_LETTER_MAXLEN = 10_000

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


def _summary(storage_dir: Path, file_path: str | None, event: EndEvent) -> dict[str, Any]:
    """Motion statistics (path length, speeds, idle) from the shard, else from the file."""
    finished = event if isinstance(event, contract.EpisodeFinished) else None
    summary: dict[str, Any] = {
        "success_detected": finished.success_detected if finished else None,
        "subtasks_detected": (
            [s.model_dump() for s in finished.subtasks_detected] if finished else []
        ),
        "duration_s": event.duration_s,
        "reason": finished.reason if finished else None,
    }
    if finished is not None and finished.motion is not None:
        # Computed by the shard from the frames it recorded: no need to read the file back.
        summary.update(finished.motion)
    elif file_path:
        from sim_fleet.episode_reader import read_episode
        from sim_fleet.episode_stats import summarize_motion

        try:
            data = read_episode(storage_dir / file_path)
            summary.update(summarize_motion(data.t_s, data.ee_pos, data.gripper).as_dict())
        except Exception as exc:  # a damaged file must not block the registry
            summary["stats_error"] = f"{type(exc).__name__}: {exc}"
    return summary


EpisodeEvent = contract.EpisodeStarted | contract.EpisodeFinished | contract.EpisodeRecovered
EndEvent = contract.EpisodeFinished | contract.EpisodeRecovered


def _metadata(event: EpisodeEvent) -> dict[str, str]:
    """A recovered episode's file metadata (MCAP metadata values are strings); else empty."""
    return event.metadata if isinstance(event, contract.EpisodeRecovered) else {}


def _seed(event: EpisodeEvent) -> int | None:
    """The layout seed an event carries: ``seed`` (started, finished) or the file's metadata
    (recovered); None when it has none."""
    if not isinstance(event, contract.EpisodeRecovered):
        return event.seed
    value = event.metadata.get("seed", "")
    return int(value) if value.isdigit() else None


def _episode(db: Session, event: EpisodeEvent, episode_id: str) -> Episode:
    episode = db.get(Episode, episode_id)
    if episode is None:
        meta = _metadata(event)
        robot_id = getattr(event, "robot_id", None) or meta.get("robot", "")
        task_name = getattr(event, "task", None) or meta.get("task", "")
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

    Raises:
        ContractError: the event does not follow `sim_fleet.contract` (nothing changed).
    """
    return apply(db, storage_dir, contract.event_from_body(kind, body))


def apply(db: Session, storage_dir: Path, event: contract.Event) -> str | None:
    """Apply one parsed fleet event (`apply_event`)."""
    if isinstance(event, contract.Fault):
        at = _utc(event.at) or dt.datetime.now(dt.UTC)
        reason = event.reason or "fault without a reason"
        record_fault(db, event.robot_id, _shard_of(event.robot_id), at, reason)
        return None
    if isinstance(event, contract.NeedsHelp | contract.Intervention):
        supervision.apply_event(db, event)
        return None
    episode_id = event.episode_id
    episode = _episode(db, event, episode_id)
    meta = _metadata(event)
    recovered = isinstance(event, contract.EpisodeRecovered)
    tutor = meta.get("tutor", "") if recovered else getattr(event, "tutor_id", None)
    episode.tutor_id = int(tutor) if tutor not in (None, "") else None
    episode.mode = str(meta.get("mode") if recovered else getattr(event, "mode", "")) or "teleop"
    session = meta.get("session") if recovered else getattr(event, "session", None)
    episode.session_id = session or None
    policy = meta.get("policy_id") if recovered else getattr(event, "policy_id", None)
    episode.policy_id = (policy or "")[:36] or None
    version = meta.get("policy_version") if recovered else getattr(event, "policy_version", None)
    episode.policy_version = (version or "")[:64] if episode.policy_id else None
    seed = _seed(event)
    if isinstance(event, contract.EpisodeStarted):
        if episode.status == EpisodeStatus.recording:
            episode.started_at = _utc(event.started_at) or episode.started_at
            episode.seed = episode.seed if seed is None else seed
        db.flush()
        return episode_id
    episode.file_path = event.file_path
    episode.bytes = event.bytes
    episode.sha256 = event.sha256
    episode.frame_count = event.frame_count
    episode.outcome = event.outcome
    episode.status = EpisodeStatus.recovered if recovered else _status_for(episode.outcome)
    if seed is not None:
        episode.seed = seed
    ended = None if recovered else _utc(getattr(event, "ended_at", None))
    # An ended episode always gets an end: one recovered from a partial that held no frame
    # has a duration of 0 (or none), and must not look as if it were still recording; one
    # whose start was never registered is new here, its start not set until the flush.
    duration = dt.timedelta(seconds=float(event.duration_s or 0.0))
    if episode.started_at is None:
        episode.started_at = (ended or dt.datetime.now(dt.UTC)) - duration
    episode.ended_at = ended or episode.started_at + duration
    episode.summary = _summary(storage_dir, episode.file_path, event)
    supervision.episode_ended(db, episode_id)
    db.execute(delete(SubtaskMarker).where(SubtaskMarker.episode_id == episode_id))
    if isinstance(event, contract.EpisodeFinished):
        for marker in event.subtask_markers:
            db.add(
                SubtaskMarker(
                    episode_id=episode_id,
                    name=marker.name,
                    index=marker.index,
                    t_s=marker.t_s,
                    source="tutor",
                )
            )
        for k, detected in enumerate(event.subtasks_detected):
            db.add(
                SubtaskMarker(
                    episode_id=episode_id,
                    name=detected.name,
                    index=k,
                    t_s=detected.t_s,
                    source="sim",
                )
            )
    db.flush()
    return episode_id


def reset_faulted_robot(client: redis.Redis, fault: contract.Fault) -> bool:
    """Send ``reset`` to the robot of a ``fault`` event if the registry shows it in state
    ``fault`` (a control request failed while it changed the robot). The reset ends any
    episode as a failure (reason "fault") and returns the robot to idle; the tutor keeps it.

    A failed reset is not answered with another one (that would loop); the robot stays in
    ``fault`` until its shard restarts. Returns whether a reset was sent.
    """
    robot_id = fault.robot_id
    if fault.request == "reset":
        return False
    raw = client.hget(bus.ROBOTS_KEY, robot_id)
    if raw is None or bus.decode_registry({robot_id: raw})[0].state != "fault":
        return False
    log.warning("robot %s is in fault (%s); resetting it", robot_id, fault.reason)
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
        # Entries dropped since the start because they did not follow the bus contract.
        self.malformed = 0
        # Entries the database refused MAX_REFUSED_ATTEMPTS times, moved to the dead letters.
        self.dead_lettered = 0
        self._refusals: dict[Any, int] = {}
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

    def _refused(self, entry_id: Any, fields: Any, kind: str, exc: Exception) -> bool:
        """Count one refusal of an entry by the database; once it has been refused
        MAX_REFUSED_ATTEMPTS times, copy it with the error to the dead-letter stream,
        acknowledge it and return True (the caller goes on with the next entry)."""
        tries = self._refusals.get(entry_id, 0) + 1
        self._refusals[entry_id] = tries
        if tries < MAX_REFUSED_ATTEMPTS:
            log.warning("the database refused fleet event %s %s (try %d)", kind, entry_id, tries)
            return False
        error = str(getattr(exc, "orig", exc))[:500]
        entry = entry_id.decode() if isinstance(entry_id, bytes) else str(entry_id)
        dead = {**fields, "entry_id": entry, "error": error, "failed_at": str(time.time())}
        pipe = self.client.pipeline()
        pipe.xadd(DEAD_LETTER_STREAM, dead, maxlen=DEAD_LETTER_MAXLEN, approximate=True)
        pipe.xack(bus.EVENTS_STREAM, bus.EVENTS_GROUP, entry_id)
        pipe.execute()
        self._refusals.pop(entry_id, None)
        self.dead_lettered += 1
        log.error(
            "fleet event %s %s refused %d times, moved to %s: %s",
            kind,
            entry,
            tries,
            DEAD_LETTER_STREAM,
            orjson.dumps(error).decode(),
        )
        return True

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
            try:
                event = contract.parse_event(fields)
            except contract.ContractError as exc:
                self.malformed += 1
                log.error("dropping malformed fleet event %s: %s", entry_id, exc)
                self.client.xack(bus.EVENTS_STREAM, bus.EVENTS_GROUP, entry_id)
                continue
            with self.session_factory() as db:
                try:
                    apply(db, self.storage_dir, event)
                    db.commit()
                except NotFound as exc:
                    db.rollback()
                    log.error("dropping fleet event %s %s: %s", event.kind, entry_id, exc.message)
                except (IntegrityError, DataError) as exc:
                    db.rollback()
                    if not self._refused(entry_id, fields, event.kind, exc):
                        raise
                    continue
            self._refusals.pop(entry_id, None)
            self.client.xack(bus.EVENTS_STREAM, bus.EVENTS_GROUP, entry_id)
            if isinstance(event, contract.Fault):
                reset_faulted_robot(self.client, event)
            if self.listener is not None:
                try:
                    self.listener(event.kind, contract.body_of(event))
                except Exception:
                    log.exception("episode listener failed")
