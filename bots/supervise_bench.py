"""``dfactory bench supervise``: a fleet running policies, answered by bot supervisors.

A private stack (Redis, the API, one fleet shard) with N robots and one policy runner: the
scripted expert drives most robots and the random baseline the `stalling` share of them.
The random policy makes no progress, so the shard's ``no_progress`` detector raises an
alert about 9 s into each of its episodes (pick_place's subtask budget,
`sim_fleet.tasks.needs_help.subtask_budget_s`). K bot supervisors
(`bots.supervisor`) answer the alerts for the measured seconds: take over, correct
with the scripted expert, hand back.

Measured meanwhile:

- ``takeover_p50_ms``/``takeover_p99_ms``: takeover request → the first state showing the
  supervisor's command applied, as the bots see it (as ``bench takeover`` measures);
- ``alert_latency_p50_ms``/``_p99_ms``: the shard's detection (its ``needs_help`` event's
  wall clock ``at``, the alert's ``raised_at``) → the first poll of ``GET /api/alerts``
  that lists the alert, polled at 20 Hz here; the /supervise page polls every 1 s, which
  adds up to 1 s for a person;
- ``inference_ms_per_batch`` (and ``_p99``): the runner's own per-period percentiles
  (``fleet:pilots``), median over the periods;
- ``runner_cpu_cores``: the runner process's CPU time over the wall time;
- ``episodes_lost``: episodes the shard started or finished in the window (``fleet:events``)
  that the registry lacks, or does not show ended, once the run is over;
- the bots' summary (`bots.supervisor.summarize`), ``errors``, ``machine_probe_us``.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, cast

import httpx
import numpy as np

from bots import accounts
from bots.bench import HeartbeatSampler, PrivateStack
from bots.supervisor import (
    SUPERVISOR_PREFIX,
    SUPERVISOR_ROLE,
    SUPERVISOR_TOKEN_NAME,
    Until,
    run_supervisors,
    summarize,
)
from bots.takeover_bench import (
    driven_robots,
    percentiles,
    register_baseline,
    start_pilot,
    supervisor_token,
    wait_until,
)
from sim_fleet.bench import cpu_seconds, machine_probe_us
from sim_fleet.pilot.deployments import PILOTS_KEY

ALERT_POLL_S = 0.05
DRIVEN_TIMEOUT_S = 120.0
# Registry rows of the episodes finished at the end of the window get this long [s].
REGISTRY_GRACE_S = 20.0


def _as_epoch_s(stamp: str) -> float:
    """An API datetime as seconds since the epoch (naive ones are UTC)."""
    parsed = dt.datetime.fromisoformat(stamp)
    if parsed.tzinfo is None:
        parsed = parsed.replace(tzinfo=dt.UTC)
    return parsed.timestamp()


class AlertWatcher:
    """Polls ``GET /api/alerts?open=true`` every `ALERT_POLL_S` in a thread; per alert,
    the delay from its ``raised_at`` to the first poll that listed it, in [ms]."""

    def __init__(self, url: str, token: str) -> None:
        self.client = httpx.Client(
            base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=10.0
        )
        self.latency_ms: dict[int, float] = {}
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="alert-watcher", daemon=True)

    def __enter__(self) -> AlertWatcher:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.client.close()

    def _run(self) -> None:
        while True:
            self._poll()
            if self._stop.wait(ALERT_POLL_S):
                return

    def _poll(self) -> None:
        """One poll: time every alert it lists for the first time."""
        try:
            res = self.client.get("/api/alerts", params={"open": "true", "limit": 500})
            res.raise_for_status()
        except httpx.HTTPError as exc:
            self.errors.append(f"alert poll: {exc}")
            return
        seen_at = time.time()
        for alert in res.json()["items"]:
            if alert["id"] not in self.latency_ms:
                raised = _as_epoch_s(alert["raised_at"])
                self.latency_ms[alert["id"]] = (seen_at - raised) * 1e3


class RunnerStatsSampler(HeartbeatSampler):
    """Reads the runners' published stats (``fleet:pilots``) once a second in a thread."""

    key = PILOTS_KEY
    thread_name = "runner-stats"

    def keep(self, stats: dict[str, Any]) -> bool:
        return "inference_ms_p50" in stats

    def inference_ms(self) -> tuple[float | None, float | None]:
        """Median over the sampled periods of the runners' p50 and p99 inference [ms]."""
        if not self.samples:
            return None, None
        p50 = np.median([s["inference_ms_p50"] for s in self.samples])
        p99 = np.median([s["inference_ms_p99"] for s in self.samples])
        return round(float(p50), 2), round(float(p99), 2)


def _episode_events(redis_url: str, since_id: bytes) -> tuple[set[str], set[str]]:
    """Ids of the episodes started and finished on ``fleet:events`` after `since_id`."""
    import redis

    from sim_fleet import bus

    client = redis.Redis.from_url(redis_url)
    started: set[str] = set()
    finished: set[str] = set()
    try:
        cursor = b"(" + since_id
        while True:
            entries = cast(
                "list[tuple[bytes, dict[bytes, bytes]]]",
                client.xrange(bus.EVENTS_STREAM, min=cursor, count=1000),
            )
            if not entries:
                break
            for _, fields in entries:
                kind, body = bus.decode_event(fields)
                if kind == "episode_started":
                    started.add(str(body["episode_id"]))
                elif kind == "episode_finished":
                    finished.add(str(body["episode_id"]))
            cursor = b"(" + entries[-1][0]
    finally:
        client.close()
    return started, finished


def _episodes_lost(database_url: str, started: set[str], finished: set[str]) -> int:
    """Started episodes the registry lacks plus finished ones it does not show ended,
    waiting up to `REGISTRY_GRACE_S` for the last events to be applied."""
    from sqlalchemy import select

    from backend.db import make_engine, make_session_factory
    from backend.episodes.models import Episode

    engine = make_engine(database_url)
    try:
        factory = make_session_factory(engine)
        deadline = time.monotonic() + REGISTRY_GRACE_S
        while True:
            with factory() as db:
                rows = dict(
                    db.execute(
                        select(Episode.id, Episode.ended_at).where(
                            Episode.id.in_(list(started | finished))
                        )
                    ).all()
                )
            lost = len((started | finished) - set(rows))
            lost += sum(1 for e in finished if e in rows and rows[e] is None)
            if lost == 0 or time.monotonic() > deadline:
                return lost
            time.sleep(0.5)
    finally:
        engine.dispose()


def _last_event_id(redis_url: str) -> bytes:
    import redis

    from sim_fleet import bus

    client = redis.Redis.from_url(redis_url)
    try:
        last = cast("list[tuple[bytes, Any]]", client.xrevrange(bus.EVENTS_STREAM, count=1))
        return last[0][0] if last else b"0-0"
    finally:
        client.close()


def run_supervise_benchmark(
    robots: int = 50,
    seconds: float = 60.0,
    *,
    supervisors: int = 5,
    stalling: float = 0.2,
    until: Until = "done",
) -> dict[str, Any]:
    """Run the benchmark on a private stack and return its result object.

    Args:
        robots: robots in the fleet, all deployed.
        seconds: wall time the bot supervisors answer alerts for [s].
        supervisors: bot supervisors.
        stalling: share of the robots given the random baseline (at least one).
        until: how far each correction goes (`bots.supervisor.BotSupervisor`).

    Raises:
        ValueError: `stalling` outside [0, 1].
        RuntimeError: the stack did not come up or the runner did not drive the robots.
    """
    if not 0.0 <= stalling <= 1.0:
        raise ValueError(f"stalling must lie in [0, 1], got {stalling}")
    stalled = min(robots, max(1, round(robots * stalling)))
    probe_before = machine_probe_us()
    errors: list[str] = []
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-supervise-") as tmp:
        stack = PrivateStack(Path(tmp), robots=robots)
        try:
            stack.start()
            stack.wait_until_ready()
            storage = stack.root / "storage"
            expert_id = register_baseline(stack.database_url, storage, "expert")
            random_id = register_baseline(stack.database_url, storage, "random")
            token = supervisor_token(stack.database_url)
            # Accounts first: password hashing is setup, not part of the measured window.
            usernames = accounts.ensure_bot_users(
                stack.database_url,
                stack.secret_key,
                supervisors,
                role=SUPERVISOR_ROLE,
                prefix=SUPERVISOR_PREFIX,
            )
            credentials = accounts.mint_tokens(stack.database_url, usernames, SUPERVISOR_TOKEN_NAME)
            pilot = start_pilot(stack)
            headers = {"Authorization": f"Bearer {token}"}
            # Watching from before the deploy: an alert raised while the runner starts, and
            # answered by a bot at its first poll, is still seen (and timed) when listed.
            with AlertWatcher(stack.url, token) as watcher:
                with httpx.Client(base_url=stack.url, headers=headers, timeout=30.0) as client:
                    ids: list[str] = []
                    for policy_id, count in ((random_id, stalled), (expert_id, robots - stalled)):
                        if count:
                            res = client.post(
                                f"/api/policies/{policy_id}/deploy", json={"count": count}
                            )
                            res.raise_for_status()
                            ids += res.json()["robots"]
                    if not wait_until(lambda: driven_robots(client) == set(ids), DRIVEN_TIMEOUT_S):
                        log = stack.log("pilot")
                        raise RuntimeError(f"the runner did not drive the robots: {log}")
                since = _last_event_id(stack.redis_url)
                cpu_before = cpu_seconds(pilot.pid)
                wall_before = time.monotonic()
                with RunnerStatsSampler(stack.redis_url) as sampler:
                    reports = asyncio.run(
                        run_supervisors(stack.url, credentials, duration_s=seconds, until=until)
                    )
                wall_s = time.monotonic() - wall_before
            runner_cores = (cpu_seconds(pilot.pid) - cpu_before) / wall_s
            errors += watcher.errors
            started, finished = _episode_events(stack.redis_url, since)
            lost = _episodes_lost(stack.database_url, started, finished)
        finally:
            stack.stop()
    bots = summarize(reports, wall_s)
    alert_p50, alert_p99 = percentiles(list(watcher.latency_ms.values()))
    inference_p50, inference_p99 = sampler.inference_ms()
    bot_errors = bots.pop("error_samples")
    return {
        "robots": robots,
        "stalling_robots": stalled,
        "seconds": seconds,
        "until": until,
        **bots,
        "alert_latency_p50_ms": alert_p50,
        "alert_latency_p99_ms": alert_p99,
        "alerts_timed": len(watcher.latency_ms),
        "inference_ms_per_batch": inference_p50,
        "inference_ms_per_batch_p99": inference_p99,
        "runner_cpu_cores": round(runner_cores, 3),
        "episodes_started": len(started),
        "episodes_finished": len(finished),
        "episodes_lost": lost,
        "errors": bots["errors"] + len(errors),
        "error_samples": (bot_errors + errors)[:5],
        "cpu_count": os.cpu_count(),
        "machine_probe_us": [probe_before, machine_probe_us()],
    }
