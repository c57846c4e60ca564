"""``dfactory bench queue``: how soon a robot that frees up reaches the next tutor.

A private stack (Redis, SQLite, the API and one shard of ``robots``) and twice as many tutors
as robots, each on its own WebSocket with an API token, so there is always a queue. Every
tutor joins, holds the robot it is assigned for a moment and releases it, then joins again
at the back. A handoff's delay runs from the holder's ``release`` to the ``assigned`` message
of the tutor who gets that robot next: the API ends the session, the shard makes the robot
idle and announces it free, the matcher assigns it and the tutor's socket carries the news.
Both times are read on this process's clock.

With ``--shift-start`` one tutor per robot joins at the same moment instead, every robot
free, and the benchmark reports each tutor's join → ``assigned``.
"""

from __future__ import annotations

import asyncio
import random
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from websockets.asyncio.client import ClientConnection, connect

from bots import accounts
from bots.bench import PrivateStack
from sim_fleet.bench import machine_probe_us

# How long a tutor keeps its robot before releasing it, in [s], drawn uniformly: random, so
# releases do not line up.
DEFAULT_HOLD_S = (1.0, 3.0)


class _Handoffs:
    """Release times by robot, and the delays measured when those robots are assigned."""

    def __init__(self, wanted: int) -> None:
        self.wanted = wanted
        self.released_at: dict[str, float] = {}
        self.delays_ms: list[float] = []
        self.errors: list[str] = []
        self.done = asyncio.Event()

    def released(self, robot_id: str) -> None:
        self.released_at[robot_id] = time.monotonic()

    def assigned(self, robot_id: str) -> None:
        released = self.released_at.pop(robot_id, None)
        if released is not None:
            self.delays_ms.append((time.monotonic() - released) * 1000.0)
            if len(self.delays_ms) >= self.wanted:
                self.done.set()


def _socket(url: str, token: str) -> Any:
    """A tutor's teleop WebSocket on the API at `url`, authenticated with an API token."""
    ws_url = "ws" + url.removeprefix("http") + "/api/teleop/ws"
    headers = {"Authorization": f"Bearer {token}"}
    return connect(ws_url, additional_headers=headers, compression=None, proxy=None)


async def _tutor(
    url: str, token: str, handoffs: _Handoffs, rng: random.Random, hold_s: tuple[float, float]
) -> None:
    async with _socket(url, token) as ws:
        while not handoffs.done.is_set():
            await ws.send('{"type":"join"}')
            assigned = await _next(ws, handoffs, "assigned")
            if assigned is None:
                return
            handoffs.assigned(str(assigned["robot_id"]))
            await asyncio.sleep(rng.uniform(*hold_s))
            if handoffs.done.is_set():
                return
            handoffs.released(str(assigned["robot_id"]))
            await ws.send('{"type":"release"}')
            if await _next(ws, handoffs, "queue", status="left") is None:
                return


async def _next(
    ws: ClientConnection, handoffs: _Handoffs, kind: str, **match: Any
) -> dict[str, Any] | None:
    """The next message of type ``kind`` (with ``match``), None once the run is over."""
    while not handoffs.done.is_set():
        try:
            raw = await asyncio.wait_for(ws.recv(), timeout=0.5)
        except TimeoutError:
            continue
        message = orjson.loads(raw)
        if message.get("type") == "error":
            handoffs.errors.append(f"{message.get('code')}: {message.get('message')}")
        if message.get("type") == kind and all(message.get(k) == v for k, v in match.items()):
            return dict(message)
    return None


async def _run(
    url: str,
    tokens: list[str],
    handoffs: _Handoffs,
    hold_s: tuple[float, float],
    timeout_s: float,
) -> None:
    rng = random.Random(0)
    tasks = [
        asyncio.create_task(_tutor(url, token, handoffs, random.Random(rng.random()), hold_s))
        for token in tokens
    ]
    try:
        await asyncio.wait_for(handoffs.done.wait(), timeout=timeout_s)
    except TimeoutError:
        handoffs.errors.append(f"only {len(handoffs.delays_ms)} handoffs in {timeout_s:.0f} s")
    handoffs.done.set()
    for task in tasks:
        try:
            await task
        except Exception as exc:  # a tutor's socket failed: reported, the others finish
            handoffs.errors.append(f"{type(exc).__name__}: {exc}")


async def _join_at_once(url: str, tokens: list[str]) -> list[float]:
    """Every tutor joins at the same moment; returns each one's join → assigned in [ms]."""
    go = asyncio.Event()
    delays: list[float] = []

    async def tutor(token: str) -> None:
        async with _socket(url, token) as ws:
            await go.wait()
            sent = time.monotonic()
            await ws.send('{"type":"join"}')
            while orjson.loads(await ws.recv()).get("type") != "assigned":
                pass
            delays.append((time.monotonic() - sent) * 1000.0)

    tasks = [asyncio.create_task(tutor(token)) for token in tokens]
    await asyncio.sleep(1.0)  # every socket open and idle
    go.set()
    await asyncio.gather(*tasks)
    return delays


def run_shift_start_benchmark(robots: int) -> dict[str, Any]:
    """`robots` tutors join at once with every robot free: the first minute of a shift."""
    probe_before = machine_probe_us()
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-queue-") as tmp:
        stack = PrivateStack(Path(tmp), robots=robots)
        try:
            stack.start()
            stack.wait_until_ready()
            names = accounts.ensure_bot_users(stack.database_url, stack.secret_key, robots)
            tokens = [c.token for c in accounts.mint_tokens(stack.database_url, names)]
            delays = np.asarray(asyncio.run(_join_at_once(stack.url, [t for t in tokens if t])))
        finally:
            stack.stop()
    return {
        "mode": "shift_start",
        "robots": robots,
        "tutors": robots,
        "assigned": int(delays.size),
        "join_to_assigned_p50_ms": round(float(np.percentile(delays, 50)), 2),
        "join_to_assigned_max_ms": round(float(delays.max()), 2),
        "machine_probe_us": [probe_before, machine_probe_us()],
    }


def run_queue_benchmark(
    robots: int,
    handoffs: int,
    hold_s: tuple[float, float] = DEFAULT_HOLD_S,
    timeout_s: float = 600.0,
) -> dict[str, Any]:
    """Measure `handoffs` robot handoffs between 2 × `robots` tutors on a private stack, each
    tutor holding a robot for a time drawn from `hold_s` in [s]."""
    probe_before = machine_probe_us()
    measured = _Handoffs(handoffs)
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-queue-") as tmp:
        stack = PrivateStack(Path(tmp), robots=robots)
        try:
            stack.start()
            stack.wait_until_ready()
            names = accounts.ensure_bot_users(stack.database_url, stack.secret_key, 2 * robots)
            tokens = [c.token for c in accounts.mint_tokens(stack.database_url, names)]
            started = time.monotonic()
            asyncio.run(_run(stack.url, [t for t in tokens if t], measured, hold_s, timeout_s))
            wall = time.monotonic() - started
        finally:
            stack.stop()
    delays = np.asarray(measured.delays_ms or [float("nan")])
    return {
        "mode": "handoffs",
        "robots": robots,
        "tutors": 2 * robots,
        "hold_s": list(hold_s),
        "handoffs": len(measured.delays_ms),
        "handoffs_per_s": round(len(measured.delays_ms) / wall, 2),
        "wall_s": round(wall, 2),
        "assignment_delay_p50_ms": round(float(np.percentile(delays, 50)), 2),
        "assignment_delay_p99_ms": round(float(np.percentile(delays, 99)), 2),
        "assignment_delay_max_ms": round(float(delays.max()), 2),
        "within_100_ms": round(float(np.mean(delays <= 100.0)), 4),
        "errors": len(measured.errors),
        "error_samples": measured.errors[:5],
        "machine_probe_us": [probe_before, machine_probe_us()],
    }
