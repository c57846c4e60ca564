"""Worker heartbeats in Redis: how the API tells which Celery workers are alive.

Each worker's main process runs a thread (started on ``worker_ready``) that writes its entry
in the ``workers:heartbeat`` hash every `HEARTBEAT_PERIOD_S`: the Celery node name → JSON
``{"heartbeat_at": unix s, "pid": …, "concurrency": …}``. The API's health check reads the
hash (one ``HGETALL``) instead of asking the broker for a ping reply, so its answer never
waits on a worker. A worker that stops removes its entry; one that was killed leaves an
entry that goes stale after `HEARTBEAT_TIMEOUT_S` and is pruned by the next beat of any
worker after `PRUNE_AFTER_S`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import orjson
import redis

log = logging.getLogger(__name__)

HEARTBEAT_KEY = "workers:heartbeat"
HEARTBEAT_PERIOD_S = 1.0
# A worker's main process only schedules work (tasks run in its pool), so its beats keep
# their pace even at nice 10 on a busy host; a few missed beats still count as alive.
HEARTBEAT_TIMEOUT_S = 10.0
PRUNE_AFTER_S = 3600.0


@dataclass(frozen=True)
class WorkerBeat:
    """One worker as its last heartbeat shows it.

    Attributes:
        name: the Celery node name (``dfactory@host``).
        heartbeat_at: UNIX time of the beat in [s].
        pid: process id of the worker's main process.
        concurrency: processes in its pool.
    """

    name: str
    heartbeat_at: float
    pid: int
    concurrency: int

    def alive(self, now_s: float, timeout_s: float = HEARTBEAT_TIMEOUT_S) -> bool:
        return now_s - self.heartbeat_at <= timeout_s


def encode_beat(pid: int, concurrency: int, now_s: float | None = None) -> bytes:
    at = time.time() if now_s is None else now_s
    return orjson.dumps({"heartbeat_at": at, "pid": pid, "concurrency": concurrency})


def decode_beats(raw: Mapping[Any, Any]) -> list[WorkerBeat]:
    """Parse ``HGETALL workers:heartbeat``; entries that are not valid JSON are skipped."""
    beats = []
    for key, value in raw.items():
        try:
            data = orjson.loads(value)
            beat = WorkerBeat(
                name=key.decode() if isinstance(key, bytes) else str(key),
                heartbeat_at=float(data["heartbeat_at"]),
                pid=int(data.get("pid", 0)),
                concurrency=int(data.get("concurrency", 0)),
            )
        except (orjson.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        beats.append(beat)
    return sorted(beats, key=lambda b: b.name)


class Heartbeat(threading.Thread):
    """Writes one worker's heartbeat every `HEARTBEAT_PERIOD_S` until `stop` is called.

    Args:
        client: a Redis client with a socket timeout, so a beat never hangs.
        name: the worker's Celery node name.
        concurrency: processes in its pool (shown by the health report).
    """

    def __init__(self, client: redis.Redis, name: str, concurrency: int) -> None:
        super().__init__(name="dfactory-worker-heartbeat", daemon=True)
        self.client = client
        self.worker_name = name
        self.concurrency = concurrency
        self._stopped = threading.Event()
        self._warned = False

    def beat(self) -> None:
        now = time.time()
        pipe = self.client.pipeline(transaction=False)
        pipe.hset(HEARTBEAT_KEY, self.worker_name, encode_beat(os.getpid(), self.concurrency, now))
        pipe.hgetall(HEARTBEAT_KEY)
        _, raw = pipe.execute()
        gone = [b.name for b in decode_beats(raw) if now - b.heartbeat_at > PRUNE_AFTER_S]
        if gone:
            self.client.hdel(HEARTBEAT_KEY, *gone)

    def run(self) -> None:
        while not self._stopped.is_set():
            try:
                self.beat()
                self._warned = False
            except redis.RedisError as exc:
                if not self._warned:  # once per outage, not once a second
                    log.warning("worker heartbeat failed (%s); retrying", exc)
                    self._warned = True
            self._stopped.wait(HEARTBEAT_PERIOD_S)

    def stop(self) -> None:
        """Stop beating and remove this worker's entry (it is no longer a live worker)."""
        self._stopped.set()
        self.join(timeout=2 * HEARTBEAT_PERIOD_S)
        with contextlib.suppress(redis.RedisError):  # else the entry goes stale on its own
            self.client.hdel(HEARTBEAT_KEY, self.worker_name)
        self.client.close()


_running: list[Heartbeat] = []


def start_heartbeat(redis_url: str, name: str, concurrency: int) -> Heartbeat:
    """Start this process's heartbeat thread (once) and write the first beat at once."""
    from kit.redis import connect

    if not _running:
        heartbeat = Heartbeat(connect(redis_url, timeout_s=2.0), name, concurrency)
        heartbeat.start()
        _running.append(heartbeat)
    return _running[0]


def stop_heartbeat() -> None:
    while _running:
        _running.pop().stop()
