"""``dfactory bench teleop``: N bot tutors teleoperating N robots through the public protocol.

Unless given the URL of a running stack, the benchmark starts its own on free ports in a
temporary directory: a private Redis, a migrated and seeded SQLite database (or a throwaway
PostgreSQL cluster, `PrivateStack.postgres`), the API (``dfactory api``; one or more
replicas, `PrivateStack.api_replicas`) and N robots in one or more fleet shards
(``dfactory fleet``, ``--shards``; one by default), each process in its own process group
so that all of them are stopped at the end. Once ``/api/health`` shows the robots online,
N bots (one asyncio process per core, see `default_bot_processes`) queue, get a robot each
and drive episodes for the given wall time at 30 commands per second each.

The result adds to the bots' summary (see `bots.runner.summarize`) the CPU each
process used, in cores averaged over the run, which tells what dominates on a small machine,
and how busy the whole machine was meanwhile (``cpu_cores_machine``: every process and the
kernel).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import httpx
import numpy as np

from bots import accounts, runner
from bots.postgres import PostgresCluster
from sim_fleet import bus
from sim_fleet.bench import cpu_seconds, machine_probe_us
from sim_fleet.capacity import split_robots

STOP_GRACE_S = 15.0
HEALTH_TIMEOUT_S = 120.0
_CLOCK_TICKS_S = os.sysconf("SC_CLK_TCK")


def machine_busy_s() -> float:
    """CPU time in [s] all cores of this machine have spent busy since boot (/proc/stat)."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle, iowait = fields[3], fields[4]
    return (sum(fields[:8]) - idle - iowait) / _CLOCK_TICKS_S


@dataclass
class PrivateStack:
    """Redis, the API and the fleet shards, started for one benchmark run.

    The robots are split evenly over the shards (the first ones get one more); with no
    robots there is no fleet, only Redis and the API. With `postgres` the database is a
    throwaway PostgreSQL cluster in `root` (`bots.postgres`), stopped with the stack; with
    `api_replicas` above 1 the API runs as that many processes on ports of their own
    (``api``, ``api1``, …; ``urls``), sharing the database, Redis and the storage folder.
    ``url`` is the first replica's.
    """

    root: Path
    robots: int
    shards: int = 1
    control_hz: float | None = None
    secret_key: str = field(default_factory=lambda: secrets.token_urlsafe(32))
    processes: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    url: str = ""
    database_url: str = ""
    redis_url: str = ""
    argv: dict[str, list[str]] = field(default_factory=dict)
    redis_port: int = 0
    postgres: bool = False
    api_replicas: int = 1
    urls: list[str] = field(default_factory=list)
    cluster: PostgresCluster | None = None

    @property
    def database(self) -> str:
        """``postgresql`` or ``sqlite``: the database the stack runs on."""
        return "postgresql" if self.postgres else "sqlite"

    @property
    def api_names(self) -> list[str]:
        """The API replicas' child names: ``api``, ``api1``, …"""
        return ["api" if r == 0 else f"api{r}" for r in range(self.api_replicas)]

    def start(self) -> None:
        """Start every process (class docstring); `stop` stops what started, even after a
        failure here.

        Raises:
            bots.postgres.PostgresMissingError: `postgres` without PostgreSQL's server tools.
            RuntimeError: the PostgreSQL cluster did not start.
        """
        from backend import migrate
        from backend.db import make_engine, make_session_factory, session_scope
        from backend.seed import seed_tasks
        from kit.redis import free_port, start_redis_server

        if self.api_replicas < 1:
            raise ValueError(f"api_replicas must be 1 or more, got {self.api_replicas}")
        if self.postgres:
            # First: a missing PostgreSQL fails the run before anything else starts.
            self.cluster = PostgresCluster(self.root / "postgres")
            self.database_url = self.cluster.start()
        else:
            self.database_url = f"sqlite:///{self.root / 'dfactory.db'}"
        redis_port = free_port()
        api_ports = [free_port() for _ in range(self.api_replicas)]
        self.redis_port = redis_port
        self.processes["redis"] = start_redis_server(redis_port, self.root / "redis")
        self.redis_url = f"redis://127.0.0.1:{redis_port}/0"
        migrate.upgrade(self.database_url)
        engine = make_engine(self.database_url)
        for db in session_scope(make_session_factory(engine)):
            seed_tasks(db)
        engine.dispose()
        children = [
            (name, ["api", "--port", str(port)])
            for name, port in zip(self.api_names, api_ports, strict=True)
        ]
        per_shard = split_robots(self.robots, self.shards) if self.robots else []
        for shard, robots in enumerate(per_shard):
            args = ["fleet", "--robots", str(robots), "--shard", str(shard)]
            if self.control_hz is not None:
                args += ["--control-hz", str(self.control_hz)]
            children.append((f"fleet{shard}", args))
        for name, args in children:
            self.spawn(name, args)
        self.urls = [f"http://127.0.0.1:{port}" for port in api_ports]
        self.url = self.urls[0]

    def env(self) -> dict[str, str]:
        """The environment of the stack's ``dfactory`` children."""
        return {
            **os.environ,
            "DFACTORY_DATABASE_URL": self.database_url,
            "DFACTORY_REDIS_URL": self.redis_url,
            "DFACTORY_STORAGE_DIR": str(self.root / "storage"),
            "DFACTORY_SECRET_KEY": self.secret_key,
            "DFACTORY_ENVIRONMENT": "development",
        }

    def spawn(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        """Start ``dfactory <args>`` as the child `name`, in its own process group, logged
        (appended) to ``<name>.log``; `restart` starts it again the same way."""
        self.argv[name] = list(args)
        log = open(self.root / f"{name}.log", "ab")  # noqa: SIM115 - the child owns it
        proc = subprocess.Popen(
            [sys.executable, "-m", "cli", *args],
            env=self.env(),
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
        log.close()
        self.processes[name] = proc
        return proc

    def restart(self, name: str) -> subprocess.Popen[bytes]:
        """Start the child `name` again, as ``dfactory up`` restarts one that died: what is
        left of its process group (a Celery pool, a shard's recorder) is killed first.
        Redis comes back on the same port with the same append-only file.

        Raises:
            KeyError: no child of that name.
            RuntimeError: Redis did not start again.
        """
        from kit.redis import start_redis_server

        old = self.processes[name]
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(old.pid, signal.SIGKILL)
        old.wait()
        if name == "redis":
            self.processes[name] = start_redis_server(self.redis_port, self.root / "redis")
            return self.processes[name]
        return self.spawn(name, self.argv[name])

    def wait_until_ready(self, timeout_s: float = HEALTH_TIMEOUT_S) -> None:
        """Return once every API replica answers and every robot (if any) is online.

        Raises:
            RuntimeError: a process died or the stack was not ready in time (with its log).
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for name, proc in self.processes.items():
                if proc.poll() is not None:
                    raise RuntimeError(f"{name} exited with {proc.returncode}: {self.log(name)}")
            with contextlib.suppress(httpx.HTTPError, ValueError, KeyError, TypeError):
                components = [
                    httpx.get(f"{url}/api/health", timeout=5.0).json()["components"]
                    for url in self.urls or [self.url]
                ]
                if self.robots == 0:
                    return
                fleet = components[0]["fleet"]
                if fleet["status"] == "ok" and fleet["detail"]["robots_online"] >= self.robots:
                    return
            time.sleep(0.5)
        raise RuntimeError(f"stack not ready after {timeout_s:.0f} s: {self.log('api')}")

    def log(self, name: str, tail_chars: int = 2000) -> str:
        path = self.root / f"{name}.log"
        return path.read_text(errors="replace")[-tail_chars:] if path.exists() else ""

    def stop(self) -> None:
        """SIGTERM every process group (those added by `spawn` and the fleet first, then the
        API replicas, Redis and PostgreSQL last), then SIGKILL."""
        fleets = [name for name in self.processes if name.startswith("fleet")]
        apis = self.api_names
        others = [n for n in self.processes if n not in {*fleets, *apis, "redis"}]
        for name in (*others, *fleets, *apis, "redis"):
            proc = self.processes.get(name)
            if proc is None:
                continue
            with contextlib.suppress(ProcessLookupError, PermissionError):
                if name == "redis":
                    proc.terminate()
                else:
                    os.killpg(proc.pid, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=STOP_GRACE_S)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                if name == "redis":
                    proc.kill()
                else:
                    os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        if self.cluster is not None:
            self.cluster.stop()


class HeartbeatSampler:
    """Reads a Redis hash of per-process heartbeats (a stats object per field, with
    ``heartbeat_at``) once a second in a thread and keeps each new period's stats that
    `keep` accepts, in ``samples``."""

    key = ""
    thread_name = "heartbeat-sampler"

    def __init__(self, redis_url: str) -> None:
        import redis

        self.client = redis.Redis.from_url(redis_url)
        self.samples: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)

    def keep(self, stats: dict[str, Any]) -> bool:
        return True

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.client.close()

    def _run(self) -> None:
        import orjson
        import redis

        last_heartbeat: dict[Any, float] = {}
        while not self._stop.wait(1.0):
            with contextlib.suppress(redis.RedisError, ValueError):
                for field_name, raw in self.client.hgetall(self.key).items():  # type: ignore[union-attr]
                    stats = orjson.loads(raw)
                    if stats.get("heartbeat_at") != last_heartbeat.get(field_name):
                        last_heartbeat[field_name] = stats.get("heartbeat_at")
                        if self.keep(stats):
                            self.samples.append(stats)


class ShardTimingSampler(HeartbeatSampler):
    """Reads the shard's timing from ``fleet:shards`` once a second while the bots drive.

    The shard reports percentiles over each heartbeat period; the summary is the median of
    every period's value, so the run's start and wind-down do not dominate it.
    """

    key = bus.SHARDS_KEY
    thread_name = "shard-timing"

    def keep(self, stats: dict[str, Any]) -> bool:
        return bool(stats.get("driven"))

    def summary(self) -> dict[str, Any]:
        """``fleet_<name>`` = the median over the sampled periods of every shard, for every
        ``*_ms`` field and ``real_time_factor`` (sim seconds per wall second: below 1, the
        fleet fell behind real time)."""
        names = sorted(
            {
                k
                for sample in self.samples
                for k in sample
                if k.endswith("_ms") or k == "real_time_factor"
            }
        )
        return {
            f"fleet_{name}": round(
                float(np.median([s[name] for s in self.samples if name in s])), 2
            )
            for name in names
        }


def default_bot_processes(sessions: int) -> int:
    return max(1, min(os.cpu_count() or 1, 4, -(-sessions // 25)))


def run_teleop_benchmark(
    sessions: int,
    seconds: float,
    *,
    task: str = "pick_place",
    url: str | None = None,
    seed: int = 0,
    command_hz: float = 30.0,
    bot_processes: int | None = None,
    bot_nice: int = 0,
    shards: int = 1,
    control_hz: float | None = None,
    robots: int | None = None,
) -> dict[str, Any]:
    """Run the benchmark and return its result object.

    Args:
        sessions: bots, and (unless ``robots``) robots in the private fleet.
        seconds: wall time the bots drive for in [s].
        task: the task every bot queues for.
        url: a running stack to use; its database and secret key are read from the
            ``DFACTORY_*`` settings. None starts a private stack.
        seed: seeds the bots' styles and episodes.
        command_hz: commands per second per bot.
        bot_processes: worker processes for the bots; None: one per core, at most 4, and
            no more than one per 25 bots.
        bot_nice: CPU niceness of the bot processes (see `runner.run_bot_processes`).
        shards: fleet shards of the private stack. Each ticks at its own phase of the
            period; on a 2-core machine one shard (and its recorder process) leaves the
            API and the bots more of the CPU than two.
        control_hz: the private fleet's control rate in [Hz]; None: the settings' default.
        robots: robots of the private fleet (at least ``sessions``; None: ``sessions``);
            those no bot holds wait for a tutor, resting, as in a fleet larger than the
            tutors on shift. The platform's CPU per 100 sessions then includes them.

    Raises:
        ValueError: fewer robots than sessions.
    """
    robots = sessions if robots is None else robots
    if robots < sessions:
        raise ValueError(f"expected at least one robot per session, got {robots} for {sessions}")
    if bot_processes is None:
        bot_processes = default_bot_processes(sessions)

    def drive(database_url: str, secret_key: str, base_url: str) -> dict[str, Any]:
        return runner.run_bot_tutors(
            database_url,
            secret_key,
            base_url,
            count=sessions,
            task=task,
            episodes=None,
            duration_s=seconds,
            seed=seed,
            auth="token",
            command_hz=command_hz,
            processes=bot_processes,
            nice=bot_nice,
        )

    if url is not None:
        from backend.preflight import load_settings

        settings = load_settings()
        result = drive(settings.database_url, settings.secret_key, url)
        return {"stack": url, "seconds": seconds, "task": task, **result}
    probe_before = machine_probe_us()
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-teleop-") as tmp:
        stack = PrivateStack(Path(tmp), robots=robots, shards=shards, control_hz=control_hz)
        try:
            stack.start()
            stack.wait_until_ready()
            # Accounts first: password hashing is setup, not part of the measured window.
            accounts.ensure_bot_users(stack.database_url, stack.secret_key, sessions)
            # A shard's CPU includes its recorder process's.
            cpu_before = {
                name: cpu_seconds(p.pid, descendants=True) for name, p in stack.processes.items()
            }
            machine_before = machine_busy_s()
            wall_before = time.monotonic()
            with ShardTimingSampler(stack.redis_url) as sampler:
                result = drive(stack.database_url, stack.secret_key, stack.url)
            wall = time.monotonic() - wall_before
            used = {
                name: (cpu_seconds(p.pid, descendants=True) - cpu_before[name]) / wall
                for name, p in stack.processes.items()
            }
            cpu = {
                "cpu_cores_redis": round(used["redis"], 2),
                "cpu_cores_api": round(used["api"], 2),
                "cpu_cores_fleet": round(
                    sum(v for k, v in used.items() if k.startswith("fleet")), 2
                ),
            }
            # Everything the machine did meanwhile: other processes and the kernel's loopback
            # network work compete for the same cores.
            cpu["cpu_cores_machine"] = round((machine_busy_s() - machine_before) / wall, 2)
            # The platform (API + fleet + Redis) scaled to 100 sessions: the figure to compare
            # between runs and, divided by the probe, between machines.
            platform = cpu["cpu_cores_redis"] + cpu["cpu_cores_api"] + cpu["cpu_cores_fleet"]
            cpu["platform_cpu_cores_per_100_sessions"] = round(platform * 100 / sessions, 2)
            cpu.update(sampler.summary())
        finally:
            stack.stop()
    return {
        "stack": "private",
        "robots": robots,
        "shards": len(split_robots(robots, shards)),
        "seconds": seconds,
        "task": task,
        "bot_nice": bot_nice,
        "cpu_count": os.cpu_count(),
        **result,
        **cpu,
        "machine_probe_us": [probe_before, machine_probe_us()],
    }
