"""Run N bot tutors in one or more asyncio processes and summarize what they did.

`run_bots` drives already-authenticated bots (one `BotClient` each, gathered); `summarize`
turns their reports into the one JSON object ``dfactory bot`` and ``dfactory bench teleop``
print. `run_bot_tutors` is the whole ``dfactory bot`` command: accounts, authentication,
the run (split over worker processes when asked), and the cleanup of its API tokens.

Bots measure their own latency, so a bot process whose event loop is nearly always busy adds
its own queueing to what it measures; several processes keep each loop mostly idle.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Literal

import numpy as np

from bots import accounts
from bots.client import BotClient, BotReport, Credentials
from bots.style import sample_style
from sim_fleet.collector import freeze_long_lived

AuthMode = Literal["password", "token"]
# One API, or several replicas of it that bots are spread over (`replica_url`).
BaseUrls = str | Sequence[str]
REGISTRY_CONCURRENCY = 4
ARRIVAL_INTERVAL_S = 0.05


def replica_url(base_url: BaseUrls, index: int) -> str:
    """The API bot `index` talks to: with several replicas, each in turn (round robin)."""
    if isinstance(base_url, str):
        return base_url
    return base_url[index % len(base_url)]


def bot_seed(seed: int, index: int) -> int:
    """The seed of bot `index` in a run seeded with `seed` (its style and its episodes)."""
    return seed * 100_003 + index


async def run_bots(
    base_url: BaseUrls,
    credentials: Sequence[Credentials],
    task: str,
    *,
    episodes: int | None = 1,
    duration_s: float | None = None,
    seed: int = 0,
    command_hz: float = 30.0,
    arrival_interval_s: float = ARRIVAL_INTERVAL_S,
    indices: Sequence[int] | None = None,
) -> list[BotReport]:
    """Run one bot per credential until each has finished its episodes or the time is up.

    Bots arrive one every arrival_interval_s in [s], as tutors starting a shift do, rather
    than all logging in, connecting and queueing in the same instant. `indices` are the
    bots' numbers in the whole run (their seeds, arrival slots and, with several
    `base_url` replicas, their replica); default 0, 1, ….
    """
    numbers = list(range(len(credentials))) if indices is None else list(indices)
    bots = [
        BotClient(
            replica_url(base_url, k),
            creds,
            task,
            sample_style(bot_seed(seed, k)),
            seed=bot_seed(seed, k),
            episodes=episodes,
            duration_s=duration_s,
            command_hz=command_hz,
        )
        for k, creds in zip(numbers, credentials, strict=True)
    ]
    # A few registry queries at a time: a hundred at once would only queue in the API.
    registry_checks = asyncio.Semaphore(REGISTRY_CONCURRENCY)

    async def arrive(k: int, bot: BotClient) -> BotReport:
        await asyncio.sleep(k * arrival_interval_s)
        return await bot.run(registry_checks)

    return list(
        await asyncio.gather(*(arrive(k, bot) for k, bot in zip(numbers, bots, strict=True)))
    )


def _percentile(values: np.ndarray, q: float, digits: int = 2) -> float | None:
    return round(float(np.percentile(values, q)), digits) if values.size else None


def summarize(reports: Sequence[BotReport], wall_s: float) -> dict[str, Any]:
    """One flat summary of a run; wall_s is the run's duration in [s].

    ``episodes_lost`` counts episodes a bot finished that the registry (``GET /api/episodes``)
    did not list as ended within the bots' grace period; ``registration_delay_*`` is the time
    from a bot's ``finish`` to the server's notification that the episode is registered.
    """
    latencies = np.asarray([ms for r in reports for ms in r.latencies_ms], dtype=float)
    to_server = np.asarray([ms for r in reports for ms in r.to_server_ms], dtype=float)
    finished = sum(len(r.finished) for r in reports)
    registered = sum(len(r.registered) for r in reports)
    outcomes = Counter(outcome for r in reports for _, outcome in r.finished)
    errors = [f"{r.username}: {e}" for r in reports for e in r.errors]
    delays = np.asarray([d for r in reports for d in r.registration_delays_s], dtype=float)
    commands = sum(r.commands_sent for r in reports)
    # Each bot's own rate over the time it drove: login and the registry check don't count.
    command_rate = sum(r.commands_sent / r.driving_s for r in reports if r.driving_s > 0)
    return {
        "sessions": len(reports),
        "wall_s": round(wall_s, 2),
        "latency_p50_ms": _percentile(latencies, 50),
        "latency_p99_ms": _percentile(latencies, 99),
        "latency_max_ms": round(float(latencies.max()), 2) if latencies.size else None,
        "latency_samples": int(latencies.size),
        # The same latency split where the shard published the state: client → published,
        # and the rest (Redis → API → client).
        "to_server_p50_ms": _percentile(to_server, 50),
        "to_server_p99_ms": _percentile(to_server, 99),
        "from_server_p50_ms": _percentile(latencies[: to_server.size] - to_server, 50)
        if to_server.size == latencies.size
        else None,
        "from_server_p99_ms": _percentile(latencies[: to_server.size] - to_server, 99)
        if to_server.size == latencies.size
        else None,
        "commands_sent": commands,
        "commands_per_s": round(command_rate, 1),
        "episodes_finished": finished,
        "episodes_success": outcomes.get("success", 0),
        "episodes_failure": outcomes.get("failure", 0),
        "episodes_registered": registered,
        "episodes_lost": finished - registered,
        "registration_delay_p50_s": _percentile(delays, 50),
        "registration_delay_max_s": round(float(delays.max()), 2) if delays.size else None,
        "subtasks_pressed": sum(r.subtasks_pressed for r in reports),
        "fumbled_grasps": sum(r.fumbles for r in reports),
        "errors": len(errors),
        "error_samples": errors[:5],
    }


def _event_loop_runner() -> Any:
    """uvloop's loop when installed (uvicorn[standard] brings it): a third of the overhead."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run
    return uvloop.run


def _run_share(
    base_url: BaseUrls,
    credentials: Sequence[Credentials],
    indices: Sequence[int],
    task: str,
    options: dict[str, Any],
) -> tuple[list[BotReport], float]:
    """One share of the bots; returns their reports and the process' CPU time in [s]."""
    cpu_before = time.process_time()
    reports = _event_loop_runner()(
        run_bots(base_url, credentials, task, indices=indices, **options)
    )
    return reports, time.process_time() - cpu_before


def _run_share_in_worker(
    base_url: BaseUrls,
    credentials: Sequence[Credentials],
    indices: Sequence[int],
    task: str,
    options: dict[str, Any],
    nice: int,
) -> tuple[list[BotReport], float]:
    """`_run_share` in a worker process of its own, at `nice`, its collector quietened."""
    if nice:
        os.nice(nice)
    freeze_long_lived()
    return _run_share(base_url, credentials, indices, task, options)


def run_bot_processes(
    base_url: BaseUrls,
    credentials: Sequence[Credentials],
    task: str,
    processes: int,
    nice: int = 0,
    **options: Any,
) -> tuple[list[BotReport], float]:
    """Run the bots round robin over `processes` worker processes (1: in this process).

    `nice` lowers the worker processes' CPU priority, so that bots sharing a machine with
    the stack only take what it leaves, as on machines of their own. Returns every bot's
    report, in bot order, and the CPU time in [s] the bots used.
    """
    if processes <= 1 or len(credentials) <= 1:
        return _run_share(base_url, credentials, range(len(credentials)), task, options)
    shares = [list(range(p, len(credentials), processes)) for p in range(processes)]
    shares = [share for share in shares if share]
    # Spawned, not forked: the parent may hold threads and connections of its own.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=len(shares), mp_context=context) as pool:
        futures = [
            pool.submit(
                _run_share_in_worker,
                base_url,
                [credentials[k] for k in share],
                share,
                task,
                options,
                nice,
            )
            for share in shares
        ]
        results = [future.result() for future in futures]
    by_index: dict[int, BotReport] = {}
    for share, (reports, _) in zip(shares, results, strict=True):
        by_index.update(zip(share, reports, strict=True))
    return [by_index[k] for k in sorted(by_index)], sum(cpu for _, cpu in results)


def run_bot_tutors(
    database_url: str,
    secret_key: str,
    base_url: str,
    *,
    count: int,
    task: str,
    episodes: int | None = 1,
    duration_s: float | None = None,
    seed: int = 0,
    auth: AuthMode = "password",
    command_hz: float = 30.0,
    processes: int = 1,
    nice: int = 0,
) -> dict[str, Any]:
    """Ensure `count` bot accounts exist, run them against the API at base_url, summarize.

    With ``auth="token"`` each bot gets an API token for this run, revoked at the end;
    with ``"password"`` bots log in over HTTP with their derived password. `processes`
    worker processes share the bots, at `nice` (with more than one process); the summary's
    ``cpu_cores_bots`` is their CPU.
    """
    usernames = accounts.ensure_bot_users(database_url, secret_key, count)
    if auth == "token":
        credentials = accounts.mint_tokens(database_url, usernames)
    else:
        credentials = accounts.password_credentials(secret_key, usernames)
    started = time.monotonic()
    try:
        reports, cpu_s = run_bot_processes(
            base_url,
            credentials,
            task,
            processes,
            nice=nice,
            episodes=episodes,
            duration_s=duration_s,
            seed=seed,
            command_hz=command_hz,
        )
    finally:
        if auth == "token":
            accounts.revoke_tokens(database_url, usernames)
    wall_s = time.monotonic() - started
    return {
        **summarize(reports, wall_s),
        "bot_processes": max(1, min(processes, count)),
        "cpu_cores_bots": round(cpu_s / wall_s, 2),
    }
