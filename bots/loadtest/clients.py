"""The load test's own clients: REST pollers, the job submitter and the CPU sampler.

The pollers read the list endpoints an operator's pages poll (episodes, robots, jobs,
alerts) and download episode files, as a dashboard and a dataset tool do; the submitter
posts a velocity-normalization job and a rewards job each round (with several API
replicas, each post to the next replica in turn); the sampler reads the
CPU time of the stack's processes every few seconds. Each writes into the run's `Ledger`
or its own samples, stamped in [s] since the run started.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import itertools
import threading
import time
from collections.abc import Sequence
from typing import Any

import httpx
import numpy as np

from bots.loadtest.ledger import Ledger, Request
from sim_fleet.bench import cpu_seconds

__all__ = ["CpuSampler", "JobSubmitter", "RestPoller"]

REQUEST_TIMEOUT_S = 30.0
LIST_ENDPOINTS = ("/api/episodes", "/api/robots", "/api/jobs", "/api/alerts")
# Statuses a submission may meet that are answers, not failures: nothing to build from yet.
REFUSALS = (404, 409, 422)


class RestPoller:
    """One REST client: every `period_s` [s], each list endpoint, then one episode file.

    The files downloaded are picked from the episodes listing in turn (seeded), so a run
    reads a spread of them rather than the newest one again and again.
    """

    def __init__(
        self,
        http: httpx.AsyncClient,
        ledger: Ledger,
        started_at: float,
        *,
        period_s: float,
        seed: int = 0,
    ) -> None:
        self.http = http
        self.ledger = ledger
        self.started_at = started_at
        self.period_s = period_s
        self.rng = np.random.default_rng([seed, 0x10AD])
        self.bytes_downloaded = 0

    async def run(self, deadline: float) -> None:
        while time.monotonic() < deadline:
            tick = time.monotonic()
            episodes: list[dict[str, Any]] = []
            for path in LIST_ENDPOINTS:
                body = await self._get(f"GET {path}", path, {"limit": 50})
                if path == "/api/episodes" and body is not None:
                    episodes = [e for e in body.get("items", []) if e.get("ended_at")]
            if episodes:
                episode = episodes[int(self.rng.integers(len(episodes)))]
                await self._download(str(episode["id"]))
            await asyncio.sleep(max(0.0, self.period_s - (time.monotonic() - tick)))

    async def _get(self, name: str, path: str, params: dict[str, Any]) -> Any:
        sent = time.monotonic()
        try:
            res = await self.http.get(path, params=params)
        except httpx.HTTPError as exc:
            self._record(name, sent, ok=False, error=f"{type(exc).__name__}: {exc}")
            return None
        ok = res.status_code == 200
        self._record(name, sent, ok=ok, error=None if ok else f"{res.status_code} {res.text[:200]}")
        return res.json() if ok else None

    async def _download(self, episode_id: str) -> None:
        name = "GET /api/episodes/{id}/file"
        sent = time.monotonic()
        try:
            async with self.http.stream("GET", f"/api/episodes/{episode_id}/file") as res:
                size = 0
                async for chunk in res.aiter_bytes():
                    size += len(chunk)
        except httpx.HTTPError as exc:
            self._record(name, sent, ok=False, error=f"{type(exc).__name__}: {exc}")
            return
        ok = res.status_code == 200 and size > 0
        self.bytes_downloaded += size
        self._record(name, sent, ok=ok, error=None if ok else f"{res.status_code}, {size} bytes")

    def _record(self, name: str, sent: float, *, ok: bool, error: str | None) -> None:
        t_s = sent - self.started_at
        self.ledger.requests.append(Request(t_s, name, (time.monotonic() - sent) * 1e3, ok))
        if error is not None:
            self.ledger.errors.append((t_s, name, error))


class JobSubmitter:
    """Submits a round of jobs (velocity normalization of the run's episodes, rewards of
    the task) every `interval_s` [s], the first after `first_s` [s]; `http` is one API's
    client or the replicas', posted to in turn.

    A round the platform refuses with a 4xx of `REFUSALS` (no finished episode yet) is
    counted in ``refused``, not as an error.
    """

    def __init__(
        self,
        http: httpx.AsyncClient | Sequence[httpx.AsyncClient],
        ledger: Ledger,
        started_at: float,
        *,
        task: str,
        since: dt.datetime,
        interval_s: float,
        first_s: float,
    ) -> None:
        self._replicas = itertools.cycle([http] if isinstance(http, httpx.AsyncClient) else http)
        self.ledger = ledger
        self.started_at = started_at
        self.task = task
        self.since = since
        self.interval_s = interval_s
        self.first_s = first_s
        self.refused: list[str] = []

    async def run(self, deadline: float) -> None:
        next_round = self.started_at + self.first_s
        while next_round < deadline:
            await asyncio.sleep(max(0.0, next_round - time.monotonic()))
            await self.submit_round()
            next_round += self.interval_s

    async def submit_round(self) -> None:
        vn = {"task": self.task, "started_after": self.since.isoformat(), "selection": "vn"}
        await self._submit("velocity_normalization", vn)
        await self._submit("rewards", {"task": self.task})

    async def _submit(self, kind: str, params: dict[str, Any]) -> None:
        sent = time.monotonic()
        t_s = sent - self.started_at
        name = f"POST /api/jobs ({kind})"
        try:
            http = next(self._replicas)
            res = await http.post("/api/jobs", json={"kind": kind, "params": params})
        except httpx.HTTPError as exc:
            self.ledger.requests.append(Request(t_s, name, (time.monotonic() - sent) * 1e3, False))
            self.ledger.errors.append((t_s, name, f"{type(exc).__name__}: {exc}"))
            return
        ms = (time.monotonic() - sent) * 1e3
        if res.status_code == 201:
            self.ledger.jobs_submitted.append(str(res.json()["id"]))
            self.ledger.requests.append(Request(t_s, name, ms, True))
        elif res.status_code in REFUSALS:
            self.refused.append(f"{kind}: {res.status_code} {res.text[:200]}")
            self.ledger.requests.append(Request(t_s, name, ms, True))
        else:
            self.ledger.requests.append(Request(t_s, name, ms, False))
            self.ledger.errors.append((t_s, name, f"{res.status_code} {res.text[:200]}"))


class CpuSampler:
    """Reads the CPU time of named processes (with their descendants) every `period_s`
    [s] in a thread; `series` holds, per process, (t_s, cores over the last period)."""

    def __init__(self, pids: dict[str, int], started_at: float, period_s: float = 2.0) -> None:
        self.pids = pids
        self.started_at = started_at
        self.period_s = period_s
        self.series: dict[str, list[tuple[float, float]]] = {name: [] for name in pids}
        self.total_s: dict[str, float] = dict.fromkeys(pids, 0.0)
        self.wall_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="loadtest-cpu", daemon=True)

    def __enter__(self) -> CpuSampler:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _read(self) -> dict[str, float]:
        used: dict[str, float] = {}
        for name, pid in self.pids.items():
            with contextlib.suppress(FileNotFoundError, ProcessLookupError):
                used[name] = cpu_seconds(pid, descendants=True)
        return used

    def _run(self) -> None:
        last, last_at = self._read(), time.monotonic()
        first_at = last_at
        while not self._stop.wait(self.period_s):
            now_used, now = self._read(), time.monotonic()
            for name, value in now_used.items():
                if name in last:
                    delta = max(0.0, value - last[name])
                    self.total_s[name] += delta
                    self.series[name].append((now - self.started_at, delta / (now - last_at)))
            last, last_at = now_used, now
            self.wall_s = now - first_at

    def cores(self) -> dict[str, float]:
        """Cores each process used on average over the sampled time."""
        if self.wall_s <= 0:
            return {}
        return {name: round(total / self.wall_s, 3) for name, total in self.total_s.items()}
