"""The matcher: a background thread in each API replica that assigns tutors to robots.

Only one replica matches at a time (a short Redis lock held under a random owner token), so
two tutors never get one robot; should a pass outlive its lock, the database's unique index
on a robot's active session refuses the second assignment. A robot with a policy deployed
on it (``fleet:deployments``) is never handed to a tutor, even while its shard has not yet
applied the deploy (`Matcher._withdraw_deployed`).
It runs when woken: a tutor joined or left, an admin changed a robot, or a shard announced a
robot free (``fleet:robot-free``, relayed by the API's hub), so an assignment reaches the
tutor within milliseconds of a robot becoming free. It also runs every ``PERIOD_S`` for
what no message announces (a disconnected tutor's grace running out, a lost hint), instead
of polling the registry 20 times a second under the event loop's GIL.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from typing import Any

import redis
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from backend.config import Settings
from backend.episodes.models import Episode, EpisodeStatus
from backend.queue import service, signals
from backend.queue.models import TeleopSession
from sim_fleet import bus
from sim_fleet.pilot import deployments

log = logging.getLogger("dfactory.queue")
LOCK_KEY = "queue:matcher-lock"
LOCK_TTL_MS = 2000
# Compare-and-delete: the lock is removed only while it still holds the caller's token.
RELEASE_LOCK_LUA = """
if redis.call('get', KEYS[1]) == ARGV[1] then
    return redis.call('del', KEYS[1])
end
return 0
"""
PERIOD_S = 0.5
# A session's robot may show it this much later than the assignment (the shard applies the
# request on its next tick); after that a robot without it has lost it (a shard restart).
RESUME_SETTLE_S = 5.0
# A lost session's assign request is sent again at most this often.
RESUME_EVERY_S = 5.0


def release(client: redis.Redis, session: TeleopSession, reason: str, **notice: Any) -> None:
    """Give a session's robot back to the fleet and tell its tutor (after the commit).

    ``notice`` fields (``code``, ``message``, …) join the tutor's ``released`` message, which
    is then kept for their next socket if none is open (see `signals.notify_user`).
    """
    signals.send_control(client, session.robot_id, "release", session=session.id)
    signals.notify_user(
        client,
        session.user_id,
        {"type": "released", "reason": reason, **notice},
        keep=bool(notice),
    )


def grace_expired_notice(grace_s: float, episode_failed: bool) -> dict[str, Any]:
    """What a tutor is told when they were gone longer than the grace period."""
    lost = "the episode ended as a failure and " if episode_failed else ""
    return {
        "code": "grace_expired",
        "message": (
            f"You were disconnected for more than {grace_s:g} s: {lost}the robot went back "
            "to the fleet. Join the queue again to continue."
        ),
        "episode_outcome": "failure" if episode_failed else None,
        "grace_s": grace_s,
        "at": time.time(),
    }


class Matcher:
    def __init__(
        self, client: redis.Redis, session_factory: sessionmaker[Session], settings: Settings
    ) -> None:
        self.client = client
        self.session_factory = session_factory
        self.settings = settings
        self.wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="queue-matcher", daemon=True)
        self._release_lock = client.register_script(RELEASE_LOCK_LUA)
        self._resent_at: dict[str, float] = {}

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.wake.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.wake.wait(PERIOD_S)
            self.wake.clear()
            try:
                self.run_once()
            except Exception:
                log.exception("matching failed; retrying")
                self._stop.wait(0.5)

    def _due_for_resume(self, lost: list[service.Assignment]) -> list[service.Assignment]:
        """The lost sessions to assign again now: their tutor resumes on the same robot."""
        now = time.monotonic()
        self._resent_at = {
            sid: at for sid, at in self._resent_at.items() if now - at < RESUME_EVERY_S
        }
        due = [a for a in lost if a.session_id not in self._resent_at]
        for a in due:
            self._resent_at[a.session_id] = now
            log.warning(
                "robot %s lost session %s (its shard restarted); assigning it again",
                a.robot_id,
                a.session_id,
            )
        return due

    def _withdraw_deployed(
        self, db: Session, made: list[service.Assignment]
    ) -> list[service.Assignment]:
        """The assignments whose robot is still not deployed, now that they are committed.

        A deploy that read the sessions before this pass committed may have taken one of
        these robots since the pass read ``fleet:deployments``. The deploy checks the
        sessions again after writing its entries, and this pass checks the entries after
        committing: whichever comes second sees the other, so a robot never goes to both.
        """
        if not made:
            return made
        taken = self.client.hmget(  # type: ignore[union-attr]
            deployments.DEPLOYMENTS_KEY, [a.robot_id for a in made]
        )
        kept = [a for a, raw in zip(made, taken, strict=True) if raw is None]
        if len(kept) < len(made):
            for a, raw in zip(made, taken, strict=True):
                if raw is not None:
                    log.warning("robot %s was deployed meanwhile; the tutor waits", a.robot_id)
                    service.withdraw(db, a.session_id, "robot deployed")
            db.commit()
        return kept

    def run_once(self) -> int:
        """One matching pass; returns the number of assignments made."""
        # Our own token, so the release below cannot delete a lock another replica took
        # after ours expired (a pass slower than LOCK_TTL_MS).
        token = secrets.token_hex(16)
        if not self.client.set(LOCK_KEY, token, nx=True, px=LOCK_TTL_MS):
            return 0
        try:
            registry = bus.decode_registry(self.client.hgetall(bus.ROBOTS_KEY))
            deployed = {
                k.decode() if isinstance(k, bytes) else str(k)
                for k in self.client.hkeys(deployments.DEPLOYMENTS_KEY)  # type: ignore[union-attr]
            }
            with self.session_factory() as db:
                expired = service.expire_disconnected(db, self.settings.queue_grace_s)
                recording = _recording_sessions(db, [s.id for s in expired])
                made = service.match(
                    db, registry, time.time(), self.settings.heartbeat_timeout_s, deployed
                )
                lost = service.lost_assignments(
                    db, registry, time.time(), self.settings.heartbeat_timeout_s, RESUME_SETTLE_S
                )
                db.commit()
                made = self._withdraw_deployed(db, made)
            resumed = self._due_for_resume(lost)
            for session in expired:
                signals.send_control(
                    self.client,
                    session.robot_id,
                    "stop_episode",
                    outcome="failure",
                    reason="tutor disconnected",
                )
                notice = grace_expired_notice(self.settings.queue_grace_s, session.id in recording)
                release(self.client, session, "tutor disconnected", **notice)
            for a in (*made, *resumed):
                signals.send_control(
                    self.client,
                    a.robot_id,
                    "assign",
                    task=a.task,
                    session=a.session_id,
                    tutor_id=a.user_id,
                )
                signals.notify_user(
                    self.client,
                    a.user_id,
                    {
                        "type": "assigned",
                        "session": a.session_id,
                        "robot_id": a.robot_id,
                        "task": a.task,
                        "instructions": a.instructions,
                        "subtasks": a.subtasks,
                        "grace_s": self.settings.queue_grace_s,
                    },
                )
            return len(made)
        except IntegrityError as exc:
            # Another replica assigned one of these robots after this pass read them (this
            # pass outlived the lock): the one-active-session-per-robot index refused it.
            # Nothing of the pass was committed or sent; the next pass sees the robot taken.
            log.warning("matching pass dropped, a robot was taken meanwhile: %s", exc.orig)
            return 0
        finally:
            self._release_lock(keys=[LOCK_KEY], args=[token])


def _recording_sessions(db: Session, session_ids: list[str]) -> set[str]:
    """The sessions among ``session_ids`` with an episode still recording."""
    if not session_ids:
        return set()
    rows = db.scalars(
        select(Episode.session_id).where(
            Episode.session_id.in_(session_ids), Episode.status == EpisodeStatus.recording
        )
    )
    return {row for row in rows if row is not None}
