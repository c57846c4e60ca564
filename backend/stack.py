"""``dfactory up``: the whole stack on one machine, supervised.

Starts an embedded Redis (unless ``DFACTORY_REDIS_URL`` is set), migrates, seeds, then runs
the API, one Celery worker, the fleet shards, the policy runners (``DFACTORY_PILOT_RUNNERS``)
and one 3D viewer as child processes, each in
its own process group so stopping the stack leaves no orphan.

A child that dies after start-up is restarted, the others keep running: its process group is
killed first (a Celery pool or a shard's recorder process may outlive their parent), then
it is started again after a back-off that doubles from `RESTART_DELAY_S` to
`MAX_RESTART_DELAY_S` and starts over once a child has run `HEALTHY_AFTER_S`. Each restart
is one line on stderr, and so is a fleet shard that runs behind real time over half a
minute, and its recovery (`backend.fleet.pace`). Only Ctrl-C or SIGTERM stops the stack; a
child dying during start-up stops it too, since that is a configuration problem a restart
would only repeat.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from backend.config import VAR_DIR, Settings
from backend.preflight import PreflightError, check_database, check_port, check_redis
from kit.redis import redact_url, start_redis_server

STOP_GRACE_S = 10.0
RESTART_DELAY_S = 0.5
MAX_RESTART_DELAY_S = 30.0
# A child that ran this long before dying is restarted at once again (back-off reset).
HEALTHY_AFTER_S = 60.0
SUPERVISE_PERIOD_S = 0.25
# How often the shards' heartbeats (one a second each) are read for `PaceWatch` [s].
PACE_PERIOD_S = 1.0


@dataclass
class Child:
    """One supervised process.

    Attributes:
        name: how the operator reads it ("fleet shard 0").
        launch: starts the process (again); returns it running.
        proc: the current process.
        started_at: monotonic time in [s] of the current process's start.
        restarts: restarts since the child last ran `HEALTHY_AFTER_S`.
        restart_at: monotonic time in [s] of the pending restart; None while it runs.
    """

    name: str
    launch: Callable[[], subprocess.Popen[bytes]]
    proc: subprocess.Popen[bytes]
    started_at: float = field(default_factory=time.monotonic)
    restarts: int = 0
    restart_at: float | None = None

    def restart_delay_s(self) -> float:
        """Back-off before restart number ``restarts`` (1, 2, …): 0.5 s, 1 s, 2 s … 30 s."""
        return min(MAX_RESTART_DELAY_S, RESTART_DELAY_S * 2.0 ** (self.restarts - 1))


@dataclass
class Stack:
    settings: Settings
    children: list[Child] = field(default_factory=list)
    stopping: bool = False

    def spawn(self, name: str, argv: list[str], env: dict[str, str]) -> Child:
        def launch() -> subprocess.Popen[bytes]:
            return subprocess.Popen(argv, env=env, start_new_session=True)

        return self.adopt(name, launch)

    def adopt(self, name: str, launch: Callable[[], subprocess.Popen[bytes]]) -> Child:
        child = Child(name, launch, launch())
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

    def supervise_once(self, now_s: float | None = None) -> None:
        """Schedule the restart of children that died; restart those whose back-off is over."""
        now = time.monotonic() if now_s is None else now_s
        for child in self.children:
            if child.restart_at is None:
                if child.proc.poll() is not None:
                    # Whatever the dead leader left in its group (pool processes, a recorder)
                    # goes too, so the new process starts alone, as on a fresh start.
                    _signal_group(child.proc, signal.SIGKILL)
                    self._schedule(child, now, f"exited with status {child.proc.returncode}")
            elif now >= child.restart_at:
                self._restart(child, now)

    def _schedule(self, child: Child, now: float, what: str) -> None:
        if now - child.started_at >= HEALTHY_AFTER_S:
            child.restarts = 0
        child.restarts += 1
        delay = child.restart_delay_s()
        child.restart_at = now + delay
        _say(f"{child.name} {what}; restarting in {delay:.1f} s (restart {child.restarts})")

    def _restart(self, child: Child, now: float) -> None:
        child.restart_at = None
        child.started_at = now
        try:
            child.proc = child.launch()
        except (OSError, RuntimeError) as exc:
            # A launch that fails counts as a death at once: the next try waits longer.
            self._schedule(child, now, f"did not start ({exc})")
            return
        _say(f"{child.name} started again (pid {child.proc.pid})")


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def _dfactory(*args: str) -> list[str]:
    return [sys.executable, "-m", "cli", *args]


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


def watch_pace(redis_url: str) -> Callable[[], None]:
    """A check to call now and then: reads the shards' heartbeats and prints what
    `backend.fleet.pace.PaceWatch` says (a shard behind real time, or recovered)."""
    import orjson
    import redis

    from backend.fleet.pace import PaceWatch
    from sim_fleet import bus

    client = redis.Redis.from_url(redis_url, socket_timeout=1.0)
    watch = PaceWatch()

    def check() -> None:
        try:
            raw = client.hgetall(bus.SHARDS_KEY)
        except redis.RedisError:
            return  # Redis restarting: the supervisor says so
        statuses = []
        for value in raw.values():  # type: ignore[union-attr]
            with contextlib.suppress(ValueError):  # not a shard's entry: skipped
                statuses.append(orjson.loads(value))
        for line in watch.observe(statuses):
            _say(line)

    return check


def fleet_layout(settings: Settings) -> list[int]:
    """Robots per shard: ``fleet_shards`` × ``fleet_robots`` when either is set, else
    ``fleet_size`` robots in the shards this machine holds in real time (printed)."""
    if {"fleet_robots", "fleet_shards"} & settings.model_fields_set:
        layout = [settings.fleet_robots] * settings.fleet_shards
        print(
            f"fleet      {sum(layout)} robots in {len(layout)} shard(s) (as configured)", flush=True
        )
        return layout
    from sim_fleet.bench import machine_probe_us
    from sim_fleet.capacity import plan_fleet

    probe = machine_probe_us()
    plan = plan_fleet(settings.fleet_size, probe, os.cpu_count() or 1, settings.fleet_control_hz)
    print(f"fleet      {plan.describe(probe, settings.fleet_control_hz)}", flush=True)
    return list(plan.per_shard)


def run_stack(settings: Settings, *, health_timeout_s: float = 90.0) -> int:
    """Bring the stack up and supervise it until Ctrl-C or SIGTERM."""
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
            port = settings.embedded_redis_port
            check_port("127.0.0.1", port, "DFACTORY_EMBEDDED_REDIS_PORT")
            password = settings.embedded_redis_password()
            stack.adopt(
                "redis",
                lambda: start_redis_server(port, VAR_DIR / "redis", password=password),
            )
            redis_url = settings.require_redis_url()
            print(
                f"redis      embedded on {redact_url(redis_url)} (password in var/redis_password)",
                flush=True,
            )
        check_redis(redis_url)
        env["DFACTORY_REDIS_URL"] = redis_url
        check_database(settings)
        migrate.upgrade(settings.database_url)
        engine = make_engine(settings.database_url)
        admin_password = None
        for db in session_scope(make_session_factory(engine)):
            seed_tasks(db)
            admin_password = ensure_first_admin(db)
        engine.dispose()
        Path(settings.storage_dir).mkdir(parents=True, exist_ok=True)

        stack.spawn("api", _dfactory("api"), env)
        stack.spawn("worker", _dfactory("worker"), env)
        for shard, robots in enumerate(fleet_layout(settings)):
            stack.spawn(
                f"fleet shard {shard}",
                _dfactory("fleet", "--robots", str(robots), "--shard", str(shard)),
                env,
            )
        for runner in range(settings.pilot_runners):
            stack.spawn(f"policy runner {runner}", _dfactory("pilot"), env)
        # Any free port: the API finds the viewer through its Redis registry entry.
        stack.spawn("viewer", _dfactory("viewer", "--port", "0"), env)
        url = f"http://{settings.host}:{settings.port}"
        wait_healthy(stack, url, health_timeout_s)
        print(f"\ndfactory is up: {url}   (API docs: {url}/docs)", flush=True)
        if admin_password is not None:
            print(
                f"first admin login: admin / {admin_password}   (shown once; change it)",
                flush=True,
            )
        else:
            print("log in with an existing account (create one: dfactory user create)", flush=True)
        print("Ctrl-C stops every process.", flush=True)
        check_pace, next_pace_s = watch_pace(redis_url), time.monotonic() + PACE_PERIOD_S
        while True:
            stack.supervise_once()
            if time.monotonic() >= next_pace_s:
                check_pace()
                next_pace_s = time.monotonic() + PACE_PERIOD_S
            time.sleep(SUPERVISE_PERIOD_S)
    except PreflightError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        print("\nstopping dfactory…", flush=True)
        return 0
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        stack.stop()
