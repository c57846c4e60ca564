"""``dfactory up``: the whole stack on one machine, supervised.

Starts an embedded Redis (unless ``DFACTORY_REDIS_URL`` is set), migrates, seeds, then runs
the API, one Celery worker, the fleet shards and one 3D viewer as child processes, each in
its own process group so stopping the stack leaves no orphan. A child that dies stops the
stack with a non-zero status.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from backend.config import VAR_DIR, Settings
from backend.kit.redis import start_redis_server
from backend.preflight import PreflightError, check_database, check_port, check_redis

STOP_GRACE_S = 10.0


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]


@dataclass
class Stack:
    settings: Settings
    children: list[Child] = field(default_factory=list)
    stopping: bool = False

    def spawn(self, name: str, argv: list[str], env: dict[str, str]) -> Child:
        proc = subprocess.Popen(argv, env=env, start_new_session=True)
        child = Child(name, proc)
        self.children.append(child)
        return child

    def stop(self) -> None:
        """Stop children in reverse start order (Redis last), each by process group:
        SIGTERM, then SIGKILL after a grace period."""
        self.stopping = True
        for child in reversed(self.children):
            _signal_group(child.proc, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.proc.wait(timeout=STOP_GRACE_S)
            # The group may hold grandchildren (Celery's pool) even after the leader exited.
            _signal_group(child.proc, signal.SIGKILL)
            child.proc.wait()

    def first_dead(self) -> Child | None:
        return next((c for c in self.children if c.proc.poll() is not None), None)


def _signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def _dfactory(*args: str) -> list[str]:
    return [sys.executable, "-m", "backend.cli", *args]


def wait_healthy(stack: Stack, url: str, timeout_s: float) -> dict[str, object]:
    """Poll the health endpoint until every component is ok.

    Raises:
        PreflightError: a child died or the stack was not healthy in time.
    """
    deadline = time.monotonic() + timeout_s
    last: dict[str, object] = {}
    while time.monotonic() < deadline:
        dead = stack.first_dead()
        if dead is not None:
            raise PreflightError(
                f"{dead.name} exited with status {dead.proc.returncode} during start-up"
            )
        try:
            last = httpx.get(f"{url}/api/health", timeout=2.0).json()
            if last.get("status") == "ok":
                return last
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(0.25)
    raise PreflightError(f"stack not healthy after {timeout_s:.0f} s: {last}")


def run_stack(settings: Settings, *, health_timeout_s: float = 90.0) -> int:
    """Bring the stack up and supervise it until a signal or a child's death."""
    from backend import migrate
    from backend.db import make_engine, make_session_factory, session_scope
    from backend.seed import ensure_first_admin, seed_tasks

    stack = Stack(settings)
    env = dict(os.environ)

    def on_signal(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_signal)
    try:
        check_port(settings.host, settings.port)
        redis_url = settings.redis_url
        if redis_url is None:
            check_port("127.0.0.1", settings.embedded_redis_port, "DFACTORY_EMBEDDED_REDIS_PORT")
            proc = start_redis_server(settings.embedded_redis_port, VAR_DIR / "redis")
            stack.children.append(Child("redis", proc))
            redis_url = settings.require_redis_url()
            print(f"redis      embedded on {redis_url}", flush=True)
        check_redis(redis_url)
        env["DFACTORY_REDIS_URL"] = redis_url
        check_database(settings)
        migrate.upgrade(settings.database_url)
        engine = make_engine(settings.database_url)
        password = None
        for db in session_scope(make_session_factory(engine)):
            seed_tasks(db)
            password = ensure_first_admin(db)
        engine.dispose()
        Path(settings.storage_dir).mkdir(parents=True, exist_ok=True)

        stack.spawn("api", _dfactory("api"), env)
        stack.spawn("worker", _dfactory("worker"), env)
        for shard in range(settings.fleet_shards):
            stack.spawn(
                f"fleet shard {shard}",
                _dfactory("fleet", "--robots", str(settings.fleet_robots), "--shard", str(shard)),
                env,
            )
        # Any free port: the API finds the viewer through its Redis registry entry.
        stack.spawn("viewer", _dfactory("viewer", "--port", "0"), env)
        url = f"http://{settings.host}:{settings.port}"
        wait_healthy(stack, url, health_timeout_s)
        print(f"\ndfactory is up: {url}   (API docs: {url}/docs)", flush=True)
        if password is not None:
            print(f"first admin login: admin / {password}   (shown once; change it)", flush=True)
        else:
            print("log in with an existing account (create one: dfactory user create)", flush=True)
        print("Ctrl-C stops every process.", flush=True)
        while True:
            dead = stack.first_dead()
            if dead is not None:
                print(
                    f"{dead.name} exited with status {dead.proc.returncode}; stopping the stack",
                    file=sys.stderr,
                    flush=True,
                )
                return 1
            time.sleep(0.5)
    except PreflightError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        print("\nstopping dfactory…", flush=True)
        return 0
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        stack.stop()
