"""``dfactory bench label``: N bot labelers labeling through the public API at once.

Unless given the URL of a running stack, the benchmark starts its own (``PrivateStack``
without robots: a private Redis, a migrated and seeded SQLite database and the API, each in
its own process group) in a temporary directory, then:

1. records ``episodes`` varied demonstrations of the given tasks by bot tutors in this
   process (``bots.demonstrations``: sampled operator styles with pauses, fumbles
   and failures; the fleet's recorder writes the files), and announces them on
   ``fleet:events`` as a shard does, where the API's event consumer registers them;
2. raises every task's label targets to the number of labelers (at most 100), so the
   queue does not run dry within the window (each labeler may label each episode once
   per kind);
3. runs N bot labelers (``bots.labeler``) for the given wall time, each watching
   ``speedup`` times faster than a person, and counts what the API stores.

The result is the labelers' summary (``bots.labeler_runner.summarize_labelers``)
plus the CPU each process used, in cores averaged over the labeling window, how busy the
whole machine was (``cpu_cores_machine``), and ``machine_probe_us`` before and after.
"""

from __future__ import annotations

import os
import secrets
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx
import redis

from backend.auth import service as auth_service
from backend.auth.models import Role
from backend.db import make_engine, make_session_factory, session_scope
from bots import accounts
from bots.bench import PrivateStack, machine_busy_s
from bots.demonstrations import announce, record_demonstrations, wait_until_registered
from bots.labeler import KINDS
from bots.labeler_runner import run_bot_labelers
from sim_fleet.bench import cpu_seconds, machine_probe_us

DEFAULT_TASKS = ("pick_place", "handover", "pack_items")
MAX_TARGET = 100
ADMIN_USERNAME = "bench-admin"
# Bot tutors whose episodes are labeled; two bot labelers record some too, so the rule
# "never your own episode" is exercised.
TUTORS = 4
LABELERS_WHO_RECORD = 2


def _admin_token(database_url: str) -> str:
    """An admin account with an API token (it sets the targets and checks registration)."""
    engine = make_engine(database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            admin = auth_service.create_user(
                db,
                username=ADMIN_USERNAME,
                password=secrets.token_urlsafe(24),
                roles=[Role.admin.value],
            )
            raw, _ = auth_service.create_api_token(db, admin, "label bench")
        return raw
    finally:
        engine.dispose()


def _raise_targets(url: str, headers: dict[str, str], tasks: Sequence[str], target: int) -> None:
    body = {kind: target for kind in KINDS}
    with httpx.Client(base_url=url, headers=headers, timeout=30.0) as http:
        for task in tasks:
            http.put(f"/api/tasks/{task}/label-targets", json=body).raise_for_status()


def run_label_benchmark(
    labelers: int,
    seconds: float,
    *,
    episodes: int = 40,
    tasks: Sequence[str] = DEFAULT_TASKS,
    kinds: Sequence[str] = KINDS,
    speedup: float = 10.0,
    seed: int = 0,
    url: str | None = None,
) -> dict[str, Any]:
    """Run the benchmark and return its result object (see the module docstring).

    Args:
        labelers: bot labelers.
        seconds: wall time they label for in [s].
        episodes: demonstrations recorded for them (private stack only).
        tasks: the tasks of those demonstrations, round robin.
        kinds: the label kinds the bots do.
        speedup: how many times faster than a person the bots watch (0: no waiting).
        seed: seeds the demonstrations and the labelers' noise.
        url: a running stack to label on (its database and secret key are read from the
            ``DFACTORY_*`` settings; nothing is recorded, no target changed); None starts
            a private stack.
    """
    if url is not None:
        from backend.preflight import load_settings

        settings = load_settings()
        result = run_bot_labelers(
            settings.database_url,
            settings.secret_key,
            url,
            count=labelers,
            kinds=kinds,
            duration_s=seconds,
            seed=seed,
            speedup=speedup,
        )
        return {"stack": url, "seconds": seconds, **result}
    probe_before = machine_probe_us()
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-label-") as tmp:
        stack = PrivateStack(Path(tmp), robots=0)
        try:
            stack.start()
            stack.wait_until_ready()
            # Accounts first: password hashing is setup, not part of the measured window.
            tutors = accounts.ensure_bot_users(stack.database_url, stack.secret_key, TUTORS)
            names = accounts.ensure_bot_users(
                stack.database_url,
                stack.secret_key,
                labelers,
                role=accounts.LABELER_ROLE,
                prefix=accounts.LABELER_PREFIX,
            )
            recorders = [*tutors, *names[:LABELERS_WHO_RECORD]]
            ids = accounts.user_ids(stack.database_url, recorders)
            labeler_ids = {ids[name] for name in names[:LABELERS_WHO_RECORD]}
            headers = {"Authorization": f"Bearer {_admin_token(stack.database_url)}"}
            started = time.perf_counter()
            demos = record_demonstrations(
                Path(tmp) / "storage", episodes, tasks, [ids[n] for n in recorders], seed=seed
            )
            record_s = time.perf_counter() - started
            client = redis.Redis.from_url(stack.redis_url)
            try:
                announce(client, demos)
            finally:
                client.close()
            wait_until_registered(stack.url, headers, [d.episode_id for d in demos])
            target = min(MAX_TARGET, max(labelers, 1))
            _raise_targets(stack.url, headers, tasks, target)
            cpu_before = {name: cpu_seconds(p.pid) for name, p in stack.processes.items()}
            machine_before = machine_busy_s()
            wall_before = time.monotonic()
            result = run_bot_labelers(
                stack.database_url,
                stack.secret_key,
                stack.url,
                count=labelers,
                kinds=kinds,
                duration_s=seconds,
                seed=seed,
                speedup=speedup,
            )
            wall = time.monotonic() - wall_before
            used = {
                name: (cpu_seconds(p.pid) - cpu_before[name]) / wall
                for name, p in stack.processes.items()
            }
            machine = (machine_busy_s() - machine_before) / wall
        finally:
            stack.stop()
    return {
        "stack": "private",
        "seconds": seconds,
        "episodes": len(demos),
        "tasks": list(tasks),
        "episodes_by_labelers": sum(1 for d in demos if d.tutor_id in labeler_ids),
        "targets": target,
        "record_s": round(record_s, 2),
        "cpu_count": os.cpu_count(),
        **result,
        "cpu_cores_api": round(used["api"], 2),
        "cpu_cores_redis": round(used["redis"], 2),
        "cpu_cores_machine": round(machine, 2),
        "machine_probe_us": [probe_before, machine_probe_us()],
    }
