"""The viewer's subscription to robot state: only the robots someone is looking at.

One thread owns the Redis pub/sub connection (redis-py's pub/sub is not safe for concurrent
use): `want`/`unwant` from other threads only queue changes, which the thread applies between
reads. States are latest-wins: after each read the backlog is drained and only the newest
state per robot is handed on, at most ``max_fps`` times a second per robot.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import redis

from sim_fleet import bus

log = logging.getLogger("dfactory.viewer")
StateHandler = Callable[[str, dict[str, Any]], None]


class StateFeed:
    """Reads ``robot:{id}:state`` for watched robots and calls ``on_state(robot_id, state)``.

    Args:
        client: Redis client (bytes responses).
        on_state: called on the feed's thread with the newest decoded state.
        max_fps: most states per robot and second handed on.
    """

    def __init__(self, client: redis.Redis, on_state: StateHandler, max_fps: float) -> None:
        self.client = client
        self.on_state = on_state
        self.min_interval_s = 1.0 / max_fps
        self._watchers: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._changes: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="state-feed", daemon=True)
        self.states_in = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def want(self, robot_id: str) -> None:
        with self._lock:
            self._watchers[robot_id] += 1
            if self._watchers[robot_id] == 1:
                self._changes.put(robot_id)

    def unwant(self, robot_id: str) -> None:
        with self._lock:
            self._watchers[robot_id] -= 1
            if self._watchers[robot_id] <= 0:
                del self._watchers[robot_id]
                self._changes.put(robot_id)

    def _apply_changes(self, pubsub: Any, subscribed: set[str]) -> None:
        while True:
            try:
                robot_id = self._changes.get_nowait()
            except queue.Empty:
                return
            with self._lock:
                wanted = robot_id in self._watchers
            channel = bus.state_channel(robot_id)
            if wanted and channel not in subscribed:
                pubsub.subscribe(channel)
                subscribed.add(channel)
            elif not wanted and channel in subscribed:
                pubsub.unsubscribe(channel)
                subscribed.discard(channel)

    def _run(self) -> None:
        pubsub = self.client.pubsub(ignore_subscribe_messages=True)
        # A channel nobody publishes on, so reads have a subscription to wait on.
        pubsub.subscribe("viewer:keepalive")
        subscribed: set[str] = set()
        pending: dict[str, bytes] = {}
        last_sent: dict[str, float] = {}
        try:
            while not self._stop.is_set():
                try:
                    self._apply_changes(pubsub, subscribed)
                    message = pubsub.get_message(timeout=0.005 if pending else 0.05)
                    while message is not None:
                        channel = message["channel"].decode()
                        pending[channel.split(":")[1]] = message["data"]
                        self.states_in += 1
                        message = pubsub.get_message(timeout=0.0)
                except redis.RedisError:
                    log.exception("state feed read failed; retrying")
                    time.sleep(0.5)
                    continue
                now = time.monotonic()
                for robot_id in list(pending):
                    if now - last_sent.get(robot_id, 0.0) < self.min_interval_s * 0.9:
                        continue
                    payload = pending.pop(robot_id)
                    last_sent[robot_id] = now
                    try:
                        self.on_state(robot_id, bus.decode_state(payload))
                    except Exception:  # one bad state must not stop every view
                        log.exception("rendering a state of %s failed", robot_id)
        finally:
            pubsub.close()
