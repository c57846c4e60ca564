"""The processes side of ``dfactory loadtest --chaos``: kill, restart, wait for recovery.

`ChaosMonkey` runs two threads beside the load: a supervisor that, as ``dfactory up`` does,
restarts any child of the private stack that died (after `backend.stack.RESTART_DELAY_S`,
its process group killed first), and a drill thread that sends SIGKILL to each drill's
process at its scheduled time (`bots.loadtest.chaos.schedule_drills`) and measures the
time until the component is healthy again:

- API: ``/api/health`` answers;
- shard and recorder: a shard process other than the killed one heartbeats in
  ``fleet:shards``;
- worker: a worker process other than the killed one heartbeats in ``workers:heartbeat``;
- Redis: it answers PING and ``/api/health`` shows it ok.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import httpx
import orjson
import redis

from backend.stack import RESTART_DELAY_S, SUPERVISE_PERIOD_S
from bots.bench import PrivateStack
from bots.loadtest.chaos import Drill, DrillResult

__all__ = ["ChaosMonkey", "recorder_pid"]

RECOVERY_TIMEOUT_S = 60.0
PROBE_PERIOD_S = 0.1
SHARD = "fleet0"


def recorder_pid(shard_pid: int) -> int | None:
    """The recorder process of the shard `shard_pid`: its child started by
    multiprocessing's spawn (``spawn_main`` on its command line); None if there is none."""
    for task in Path(f"/proc/{shard_pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            for child in (task / "children").read_text().split():
                cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
                if b"spawn_main" in cmdline:
                    return int(child)
    return None


class ChaosMonkey:
    """Supervise the private stack and run the drills (module docstring).

    Args:
        stack: the started private stack (its worker added with `PrivateStack.spawn`).
        drills: the schedule.
        started_at: monotonic time in [s] the window started; the drills' times count from it.
        recovery_timeout_s: how long a drill waits for recovery [s].
    """

    def __init__(
        self,
        stack: PrivateStack,
        drills: Sequence[Drill],
        started_at: float,
        *,
        recovery_timeout_s: float = RECOVERY_TIMEOUT_S,
    ) -> None:
        self.stack = stack
        self.drills = list(drills)
        self.started_at = started_at
        self.recovery_timeout_s = recovery_timeout_s
        self.results: list[DrillResult] = []
        self.restarts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._supervise, name="chaos-supervisor", daemon=True),
            threading.Thread(target=self._run_drills, name="chaos-drills", daemon=True),
        ]

    def __enter__(self) -> ChaosMonkey:
        for thread in self._threads:
            thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.stop()

    def wait(self, timeout_s: float | None = None) -> None:
        """Return once every drill has run and recovered (or given up), or after timeout_s."""
        self._threads[1].join(timeout_s)

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=self.recovery_timeout_s)

    # ------------------------------------------------------------------ supervision

    def _supervise(self) -> None:
        died_at: dict[str, float] = {}
        while not self._stop.wait(SUPERVISE_PERIOD_S):
            now = time.monotonic()
            with self._lock:
                for name, proc in list(self.stack.processes.items()):
                    if proc.poll() is None:
                        died_at.pop(name, None)
                    elif now - died_at.setdefault(name, now) >= RESTART_DELAY_S:
                        died_at.pop(name)
                        self._restart(name)

    def _restart(self, name: str) -> None:
        self.restarts[name] = self.restarts.get(name, 0) + 1
        # Still dead when it fails: the next supervision round tries again.
        with contextlib.suppress(OSError, RuntimeError):
            self.stack.restart(name)

    # ------------------------------------------------------------------ drills

    def _run_drills(self) -> None:
        for drill in sorted(self.drills, key=lambda d: d.at_s):
            if self._stop.wait(max(0.0, self.started_at + drill.at_s - time.monotonic())):
                return
            self.results.append(self._drill(drill))

    def _drill(self, drill: Drill) -> DrillResult:
        name = {"shard": SHARD, "recorder": SHARD}.get(drill.process, drill.process)
        with self._lock:
            proc = self.stack.processes[name]
            pid = recorder_pid(proc.pid) if drill.process == "recorder" else proc.pid
            before = self.restarts.get(name, 0)
            killed_at, killed_wall = time.monotonic(), time.time()
            if pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            if drill.process == "redis":
                # Redis is not a ``dfactory`` child: it comes back at once, as in `dfactory up`.
                proc.wait()
                self._restart(name)
        at_s = round(killed_at - self.started_at, 2)
        if pid is None:
            return DrillResult(drill.process, at_s, -1, None, 0)
        healthy = self._probe(drill.process, proc.pid, killed_wall)
        recovery: float | None = None
        deadline = killed_at + self.recovery_timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            if healthy():
                recovery = round(time.monotonic() - killed_at, 2)
                break
            time.sleep(PROBE_PERIOD_S)
        return DrillResult(drill.process, at_s, pid, recovery, self.restarts.get(name, 0) - before)

    def _probe(self, process: str, old_pid: int, killed_wall: float) -> Callable[[], bool]:
        """A check that is true once the component of `process` is healthy again."""
        url, client = (
            self.stack.url,
            redis.Redis.from_url(
                self.stack.redis_url, socket_timeout=0.5, socket_connect_timeout=0.5
            ),
        )

        def health() -> dict[str, object] | None:
            with contextlib.suppress(httpx.HTTPError, ValueError):
                body = httpx.get(f"{url}/api/health", timeout=1.0).json()
                return body if isinstance(body, dict) else None
            return None

        def beat_from_new_process(key: str, field: str | None) -> bool:
            with contextlib.suppress(redis.RedisError, ValueError):
                raw = client.hgetall(key)
                for name, value in raw.items():  # type: ignore[union-attr]
                    key_name = name.decode() if isinstance(name, bytes) else str(name)
                    if field is not None and key_name != field:
                        continue
                    status = orjson.loads(value)
                    if status.get("pid") != old_pid and status["heartbeat_at"] > killed_wall:
                        return True
            return False

        if process == "api":
            return lambda: health() is not None
        if process in ("shard", "recorder"):
            from sim_fleet import bus

            return lambda: beat_from_new_process(bus.SHARDS_KEY, "0")
        if process == "worker":
            from workers.heartbeat import HEARTBEAT_KEY

            return lambda: beat_from_new_process(HEARTBEAT_KEY, None)

        def redis_ok() -> bool:
            with contextlib.suppress(redis.RedisError):
                if client.ping():
                    body = health() or {}
                    components = body.get("components", {})
                    return isinstance(components, dict) and (
                        components.get("redis", {}).get("status") == "ok"
                    )
            return False

        return redis_ok
