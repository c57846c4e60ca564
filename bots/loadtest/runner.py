"""``dfactory loadtest``: the whole factory at once, and a ledger of what each bot did.

Unless given the URL of a running stack, the load test starts its own (`PrivateStack`:
Redis, a migrated SQLite database, the API, the fleet shards), a Celery worker
(``dfactory worker``) and, with bot supervisors, one policy runner (``dfactory pilot``)
with a baseline policy deployed on a few robots: the random baseline on half of them (it
makes no progress, so needs-help alerts fire) and the scripted expert on the rest. The
tutors get the other robots. It then raises the label targets of the task so that the
labelers have work.

Scaled out (``postgres``, ``api_replicas``, ``shards``), the private stack runs on a
throwaway PostgreSQL cluster, with that many API processes on ports of their own and that
many fleet shards. Every client is spread over the replicas round robin: tutor, labeler and
supervisor k talk to replica k mod the replicas (a tutor's teleop WebSocket stays on its
replica), as do the REST clients, and the job submissions take the replicas in turn. The
ledger and its comparison are the same; the result names the database, the replicas and
the shards.

For the measured window, all at once: bot tutors record demonstrations, bot labelers
label what is recorded, bot supervisors answer alerts, REST clients poll the list
endpoints and download episode files, and a job round (velocity normalization, rewards)
is submitted every ``job_interval_s``, plus one after the window. The submitted jobs are
waited for, the platform gets ``grace_s`` to register the last episodes, and
`ledger.compare` sets what the bots did against what the platform stored.

Against a running stack (``url``) the accounts are made in the configured database, as
``dfactory bot --url`` does; nothing is deployed there, no label target is changed, and
the CPU of the stack's processes is not measured.

With ``chaos`` (a private stack only), fault drills run during the window: each process of
`chaos.DRILLS` is killed once at a seeded time and restarted as ``dfactory up`` would
(`bots.loadtest.drills`); the result adds one report per drill (``drills``) and the
episodes the restarted shards recovered (``episodes_recovered``).
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import os
import secrets
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import httpx

from bots import accounts
from bots import runner as tutor_runner
from bots.bench import PrivateStack, ShardTimingSampler, default_bot_processes
from bots.client import Credentials
from bots.labeler import KINDS
from bots.labeler_runner import run_labelers
from bots.loadtest.chaos import DRILLS, schedule_drills, summarize_drills
from bots.loadtest.clients import CpuSampler, JobSubmitter, RestPoller
from bots.loadtest.drills import RECOVERY_TIMEOUT_S, ChaosMonkey
from bots.loadtest.ledger import Ledger, compare
from bots.loadtest.stored import PlatformTimes, read_platform, wait_for_jobs
from bots.supervisor import (
    SUPERVISOR_PREFIX,
    SUPERVISOR_ROLE,
    SUPERVISOR_TOKEN_NAME,
    run_supervisors,
)
from sim_fleet.capacity import split_robots

__all__ = ["LoadTestConfig", "LoadTestRun", "run_loadtest"]

ADMIN_USERNAME = "loadtest-admin"
ADMIN_TOKEN_NAME = "load test run"
LABEL_TARGET = 3
DRIVEN_TIMEOUT_S = 120.0
WORKER_START_S = 60.0


@dataclass(frozen=True)
class LoadTestConfig:
    """One load test.

    Attributes:
        tutors: bot tutors (one robot each).
        labelers: bot labelers.
        supervisors: bot supervisors; with none, no policy is deployed.
        seconds: the measured window in [s].
        robots: robots of the private fleet; None: one per tutor plus two per supervisor
            (the deployed ones, at least two when there are supervisors).
        url: a running stack; None starts a private one.
        task: the task tutors record and jobs process.
        seed: seeds the bots.
        job_interval_s: period of the job rounds in [s].
        pollers: REST clients.
        poll_period_s: period of each REST client's round in [s].
        labeler_speedup: how many times faster than a person the labelers watch.
        grace_s: how long the platform may take to register the last episodes [s].
        job_timeout_s: how long the submitted jobs may take to end after the window [s].
        chaos: run the fault drills (module docstring); needs a private stack.
        drills: which drills (`chaos.DRILLS`), each once.
        postgres: the private stack on a throwaway PostgreSQL cluster, not SQLite.
        api_replicas: API processes of the private stack.
        shards: fleet shards of the private stack (at most one per robot).
    """

    tutors: int = 100
    labelers: int = 20
    supervisors: int = 2
    seconds: float = 600.0
    robots: int | None = None
    url: str | None = None
    task: str = "pick_place"
    seed: int = 0
    job_interval_s: float = 60.0
    pollers: int = 2
    poll_period_s: float = 2.0
    labeler_speedup: float = 1.0
    grace_s: float = 30.0
    job_timeout_s: float = 180.0
    chaos: bool = False
    drills: tuple[str, ...] = DRILLS
    postgres: bool = False
    api_replicas: int = 1
    shards: int = 1

    def __post_init__(self) -> None:
        for name in ("tutors", "labelers", "supervisors", "pollers"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be 0 or more, got {getattr(self, name)}")
        if self.seconds <= 0:
            raise ValueError(f"seconds must be positive, got {self.seconds}")
        if self.job_interval_s <= 0 or self.poll_period_s <= 0:
            raise ValueError("job_interval_s and poll_period_s must be positive")
        if self.robots is not None and self.robots < self.tutors:
            raise ValueError(f"robots ({self.robots}) must be at least tutors ({self.tutors})")
        if self.api_replicas < 1 or self.shards < 1:
            raise ValueError(
                f"api_replicas and shards must be 1 or more, got {self.api_replicas} and "
                f"{self.shards}"
            )
        if self.url is not None and (self.postgres or self.api_replicas > 1 or self.shards > 1):
            raise ValueError(
                "--postgres, --api-replicas and --shards shape the private stack: "
                "leave them out with --url"
            )
        if self.chaos and self.url is not None:
            raise ValueError("--chaos kills the stack's processes: it needs a private stack")
        if (
            self.chaos
            and self.tutors + self.deployed == 0
            and {"shard", "recorder"} & set(self.drills)
        ):
            raise ValueError("the shard and recorder drills need robots (tutors or supervisors)")
        if self.chaos:
            schedule_drills(self.seconds, self.seed, self.drills)  # raises on a bad schedule

    @property
    def deployed(self) -> int:
        """Robots of the private fleet driven by a deployed baseline policy."""
        if self.supervisors == 0:
            return 0
        if self.robots is not None:
            return self.robots - self.tutors
        return max(2, 2 * self.supervisors)


@dataclass
class LoadTestRun:
    """What `run_loadtest` returns: the flat result, the ledger, and the samples behind
    the report's plots."""

    result: dict[str, Any]
    ledger: Ledger
    times: PlatformTimes
    cpu_series: dict[str, list[tuple[float, float]]]


def _wait_for_worker(stack: PrivateStack, worker: subprocess.Popen[bytes]) -> None:
    from workers.celery_app import make_celery

    control = make_celery(stack.redis_url).control
    deadline = time.monotonic() + WORKER_START_S
    while not control.ping(timeout=0.5):
        if worker.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the worker did not start: {stack.log('worker')}")


def _admin_token(database_url: str) -> str:
    """The load test's admin account (made once) and an API token for this run."""
    from sqlalchemy import select

    from backend.auth import service as auth_service
    from backend.auth.models import Role, User
    from backend.db import make_engine, make_session_factory, session_scope

    engine = make_engine(database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            if db.scalar(select(User.id).where(User.username == ADMIN_USERNAME)) is None:
                auth_service.create_user(
                    db,
                    username=ADMIN_USERNAME,
                    password=secrets.token_urlsafe(24),
                    roles=[Role.admin.value],
                )
    finally:
        engine.dispose()
    token = accounts.mint_tokens(database_url, [ADMIN_USERNAME], ADMIN_TOKEN_NAME)[0].token
    assert token is not None
    return token


def _deploy_baselines(stack: PrivateStack, http: httpx.Client, count: int) -> list[str]:
    """The random baseline on half the `count` robots (at least one), the expert on the rest;
    returns once the runner drives them all."""
    from bots.takeover_bench import driven_robots, register_baseline, wait_until

    storage = stack.root / "storage"
    stalled = max(1, count // 2)
    ids: list[str] = []
    for baseline, robots in (("random", stalled), ("expert", count - stalled)):
        if robots:
            policy_id = register_baseline(stack.database_url, storage, baseline)
            res = http.post(f"/api/policies/{policy_id}/deploy", json={"count": robots})
            res.raise_for_status()
            ids += res.json()["robots"]
    if not wait_until(lambda: driven_robots(http) >= set(ids), DRIVEN_TIMEOUT_S):
        raise RuntimeError(f"the runner did not drive the robots: {stack.log('pilot')}")
    return ids


async def _run_window(
    config: LoadTestConfig,
    urls: Sequence[str],
    admin_token: str,
    tutors: Sequence[Credentials],
    labelers: Sequence[Credentials],
    supervisors: Sequence[Credentials],
    ledger: Ledger,
    started_at: float,
    since: dt.datetime,
) -> dict[str, Any]:
    """Everything at once for the window, then the last job round; the bots' counters.

    `urls` are the API replicas; every kind of client is spread over them (module
    docstring)."""
    deadline = started_at + config.seconds
    headers = {"Authorization": f"Bearer {admin_token}"}
    async with contextlib.AsyncExitStack() as clients:
        http = [
            await clients.enter_async_context(
                httpx.AsyncClient(base_url=url, headers=headers, timeout=30.0)
            )
            for url in urls
        ]
        pollers = [
            RestPoller(
                http[k % len(http)],
                ledger,
                started_at,
                period_s=config.poll_period_s,
                seed=config.seed + k,
            )
            for k in range(config.pollers)
        ]
        submitter = JobSubmitter(
            http,
            ledger,
            started_at,
            task=config.task,
            since=since,
            interval_s=config.job_interval_s,
            first_s=min(config.job_interval_s, config.seconds / 2),
        )
        # The tutors run in worker processes of their own (or a thread), the rest here.
        tutor_work = asyncio.to_thread(
            tutor_runner.run_bot_processes,
            list(urls),
            list(tutors),
            config.task,
            default_bot_processes(len(tutors)),
            episodes=None,
            duration_s=config.seconds,
            seed=config.seed,
        )
        labeler_work = run_labelers(
            list(urls),
            labelers,
            kinds=KINDS,
            duration_s=config.seconds,
            seed=config.seed,
            speedup=config.labeler_speedup,
        )
        supervisor_work = run_supervisors(list(urls), supervisors, duration_s=config.seconds)
        background = asyncio.gather(
            submitter.run(deadline), *(poller.run(deadline) for poller in pollers)
        )
        (tutor_reports, tutor_cpu_s), labeler_reports, supervisor_reports = await asyncio.gather(
            tutor_work, labeler_work, supervisor_work
        )
        await background
        await submitter.submit_round()
    for report in tutor_reports:
        # What the server confirmed, not what the bot sent: a ``finish`` may die with the API.
        ledger.episodes_recorded += sorted(report.acknowledged)
        ledger.episodes_in_flight += [e for e in report.driven if e not in report.acknowledged]
        ledger.teleop_latency_ms += report.latencies_ms
        ledger.errors += [(None, report.username, e) for e in report.errors]
    for labeler in labeler_reports:
        for kind, count in labeler.submitted.items():
            ledger.labels_sent[(labeler.username, kind)] += count
        ledger.errors += [(None, labeler.username, e) for e in labeler.errors]
    for supervisor in supervisor_reports:
        ledger.interventions_made += [(e, action) for _, e, action in supervisor.interventions]
        ledger.errors += [(None, supervisor.username, e) for e in supervisor.errors]
    return {
        "takeovers": sum(s.takeovers for s in supervisor_reports),
        "alerts_seen": len(set().union(*(s.alerts_seen for s in supervisor_reports))),
        "jobs_refused": len(submitter.refused),
        "bytes_downloaded": sum(p.bytes_downloaded for p in pollers),
        "cpu_s_tutor_bots": round(tutor_cpu_s, 2),
        "bot_reconnects": sum(r.reconnects for r in tutor_reports),
    }


def _measure(
    config: LoadTestConfig,
    database_url: str,
    secret_key: str,
    urls: Sequence[str],
    pids: dict[str, int],
    redis_url: str | None,
    chaos_stack: PrivateStack | None = None,
) -> LoadTestRun:
    """Accounts, the window (with the drills on `chaos_stack`), the jobs, the grace period
    and the comparison."""
    admin_token = _admin_token(database_url)
    tutor_names = accounts.ensure_bot_users(database_url, secret_key, config.tutors)
    labeler_names = accounts.ensure_bot_users(
        database_url,
        secret_key,
        config.labelers,
        role=accounts.LABELER_ROLE,
        prefix=accounts.LABELER_PREFIX,
    )
    supervisor_names = accounts.ensure_bot_users(
        database_url, secret_key, config.supervisors, role=SUPERVISOR_ROLE, prefix=SUPERVISOR_PREFIX
    )
    tutors = accounts.mint_tokens(database_url, tutor_names)
    labelers = accounts.mint_tokens(database_url, labeler_names, accounts.LABELER_TOKEN_NAME)
    supervisors = accounts.mint_tokens(database_url, supervisor_names, SUPERVISOR_TOKEN_NAME)
    ledger = Ledger()
    since = dt.datetime.now(dt.UTC)
    started_at = time.monotonic()
    shard_sampler = ShardTimingSampler(redis_url) if redis_url else None
    monkey = None
    if chaos_stack is not None:
        drills = schedule_drills(config.seconds, config.seed, config.drills)
        monkey = ChaosMonkey(chaos_stack, drills, started_at).__enter__()
    try:
        with CpuSampler(pids, started_at) as cpu:
            if shard_sampler is not None:
                shard_sampler.__enter__()
            try:
                counters = asyncio.run(
                    _run_window(
                        config,
                        urls,
                        admin_token,
                        tutors,
                        labelers,
                        supervisors,
                        ledger,
                        started_at,
                        since,
                    )
                )
            finally:
                if shard_sampler is not None:
                    shard_sampler.__exit__()
        window_s = time.monotonic() - started_at
        if monkey is not None:
            monkey.wait(RECOVERY_TIMEOUT_S)  # the last drill's recovery
            monkey.stop()
            chaos_stack.wait_until_ready()  # type: ignore[union-attr]
        headers = {"Authorization": f"Bearer {admin_token}"}
        with httpx.Client(base_url=urls[0], headers=headers, timeout=30.0) as http:
            wait_for_jobs(http, ledger.jobs_submitted, config.job_timeout_s)
            platform, times = read_platform(
                database_url,
                http,
                started_at=since,
                recorded=ledger.episodes_recorded,
                in_flight=ledger.episodes_in_flight,
                labelers=labeler_names,
                supervisors=supervisor_names,
                job_ids=ledger.jobs_submitted,
                grace_s=config.grace_s,
            )
    finally:
        if monkey is not None:
            monkey.stop()
        accounts.revoke_tokens(database_url, tutor_names)
        accounts.revoke_tokens(database_url, labeler_names, accounts.LABELER_TOKEN_NAME)
        accounts.revoke_tokens(database_url, supervisor_names, SUPERVISOR_TOKEN_NAME)
        accounts.revoke_tokens(database_url, [ADMIN_USERNAME], ADMIN_TOKEN_NAME)
    minutes = config.seconds / 60.0
    result: dict[str, Any] = {
        **compare(ledger, platform),
        **counters,
        "window_s": round(window_s, 1),
        "episodes_per_min": round(len(platform.episodes_stored) / minutes, 2),
        "labels_per_min": round(sum(platform.labels_stored.values()) / minutes, 2),
        "requests_per_s": round(len(ledger.requests) / config.seconds, 2),
    }
    if pids:
        result["cpu_cores"] = cpu.cores()
    if shard_sampler is not None:
        result.update(shard_sampler.summary())
    if monkey is not None:
        result.update(summarize_drills(monkey.results))
        result["episodes_recovered"] = platform.episodes_recovered
        result["bot_reconnects"] = counters.get("bot_reconnects", 0)
    return LoadTestRun(result, ledger, times, cpu.series if pids else {})


def run_loadtest(config: LoadTestConfig) -> LoadTestRun:
    """Run the load test (module docstring) and return its result and samples.

    Raises:
        RuntimeError: the private stack, its worker or its policy runner did not come up.
    """
    header: dict[str, Any] = {"config": asdict(config), "cpu_count": os.cpu_count()}
    if config.url is not None:
        from backend.preflight import load_settings

        settings = load_settings()
        database = settings.database_url.split(":", 1)[0].split("+", 1)[0]
        run = _measure(config, settings.database_url, settings.secret_key, [config.url], {}, None)
        run.result = {"stack": config.url, "database": database, **header, **run.result}
        return run
    robots = config.tutors + config.deployed
    with tempfile.TemporaryDirectory(prefix="dfactory-loadtest-") as tmp:
        stack = PrivateStack(
            Path(tmp),
            robots=robots,
            shards=config.shards,
            postgres=config.postgres,
            api_replicas=config.api_replicas,
        )
        try:
            stack.start()
            worker = stack.spawn("worker", ["worker", "--concurrency", "1"])
            if config.deployed:
                stack.spawn("pilot", ["pilot"])
            stack.wait_until_ready()
            _wait_for_worker(stack, worker)
            admin_token = _admin_token(stack.database_url)
            headers = {"Authorization": f"Bearer {admin_token}"}
            with httpx.Client(base_url=stack.url, headers=headers, timeout=30.0) as http:
                body = dict.fromkeys(KINDS, LABEL_TARGET)
                http.put(f"/api/tasks/{config.task}/label-targets", json=body).raise_for_status()
                if config.deployed:
                    _deploy_baselines(stack, http, config.deployed)
            pids = {name: proc.pid for name, proc in stack.processes.items()}
            postgres_pid = stack.cluster.pid if stack.cluster is not None else None
            if postgres_pid is not None:
                pids["postgres"] = postgres_pid  # with its backends, one per connection
            shape = {
                "database": stack.database,
                **({"database_version": stack.cluster.version} if stack.cluster else {}),
                "api_replicas": len(stack.urls),
                "shards": len(split_robots(robots, config.shards)) if robots else 0,
            }
            run = _measure(
                config,
                stack.database_url,
                stack.secret_key,
                stack.urls,
                pids,
                stack.redis_url,
                stack if config.chaos else None,
            )
        finally:
            stack.stop()
    run.result = {"stack": "private", "robots": robots, **shape, **header, **run.result}
    return run
