"""The matcher: a background thread in each API replica that assigns tutors to robots.

Only one replica matches at a time (a short Redis lock), so two tutors never get one robot.
It runs when woken: a tutor joined or left, an admin changed a robot, or a shard announced a
robot free (``fleet:robot-free``, relayed by the API's hub), so an assignment reaches the
tutor within milliseconds of a robot becoming free. It also runs every ``PERIOD_S`` for
what no message announces (a disconnected tutor's grace running out, a lost hint), instead
of polling the registry 20 times a second under the event loop's GIL.
"""

from __future__ import annotations

import logging
import threading
import time

import redis
from sqlalchemy.orm import Session, sessionmaker

from backend.config import Settings
from backend.queue import service, signals
from backend.queue.models import TeleopSession
from sim_fleet import bus

log = logging.getLogger("dfactory.queue")
LOCK_KEY = "queue:matcher-lock"
PERIOD_S = 0.5


def release(client: redis.Redis, session: TeleopSession, reason: str) -> None:
    """Give a session's robot back to the fleet and tell its tutor (after the commit)."""
    signals.send_control(client, session.robot_id, "release", session=session.id)
    signals.notify_user(client, session.user_id, {"type": "released", "reason": reason})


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

    def run_once(self) -> int:
        """One matching pass; returns the number of assignments made."""
        if not self.client.set(LOCK_KEY, b"1", nx=True, px=2000):
            return 0
        try:
            registry = bus.decode_registry(self.client.hgetall(bus.ROBOTS_KEY))
            with self.session_factory() as db:
                expired = service.expire_disconnected(db, self.settings.queue_grace_s)
                made = service.match(db, registry, time.time(), self.settings.heartbeat_timeout_s)
                db.commit()
            for session in expired:
                signals.send_control(
                    self.client,
                    session.robot_id,
                    "stop_episode",
                    outcome="failure",
                    reason="tutor disconnected",
                )
                release(self.client, session, "tutor disconnected")
            for a in made:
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
                    },
                )
            return len(made)
        finally:
            self.client.delete(LOCK_KEY)
