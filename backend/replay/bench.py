"""``dfactory bench replay``: opening a 60 s episode's replay, alone and by many labelers.

The benchmark records an episode with the real simulator and recorder (the scripted expert
packing items; ``backend.replay.recording``), so the file is the fleet's, then:

1. builds its replay in this process, cold (read the MCAP file, encode, gzip) and warm
   (the cached file), which is what the API does on the first and on every later open;
2. starts a private API (``dfactory api``, its own process, on a migrated SQLite and a
   private Redis; no fleet: replay never touches the shards), registers the episode and
   opens its replay once cold (the API builds it) and a few times warm;
3. lets ``viewers`` labelers (each with an API token) open it at the same moment, each
   ``opens`` times in a row, as a browser without a cache does: the workcell model, then
   the payload, gzip bytes as sent (no client-side decoding in the timing);
4. with ``--browser``, opens the replay page in Chromium with an empty cache and reads the
   player's navigation → first rendered frame.

``cpu_s_per_open`` is the API process's CPU time during step 3 over the opens made; the
``cached_model_*`` fields repeat step 3 with the model already cached (it is ``public,
max-age=3600``), as for every replay a labeler opens after the first. The labelers run in
this process, on the same machine as the API.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from backend.replay.recording import record_scripted_episode, register_episode
from backend.replay.service import ReplayStore
from sim_fleet.bench import cpu_seconds, machine_probe_us

STOP_GRACE_S = 10.0
READY_TIMEOUT_S = 60.0
CHROMIUM = "/usr/bin/chromium"
BROWSER_PASSWORD = "replay-bench-password"


class ApiStack:
    """Redis, a migrated and seeded SQLite database and one API process, for one run."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self.secret_key = secrets.token_urlsafe(32)
        self.database_url = f"sqlite:///{root / 'dfactory.db'}"
        self.storage_dir = root / "storage"
        self.url = ""

    def start(self) -> None:
        from backend import migrate
        from backend.db import make_engine, make_session_factory, session_scope
        from backend.seed import seed_tasks
        from kit.redis import free_port, start_redis_server

        redis_port, api_port = free_port(), free_port()
        self.processes["redis"] = start_redis_server(redis_port, self.root / "redis")
        migrate.upgrade(self.database_url)
        engine = make_engine(self.database_url)
        for db in session_scope(make_session_factory(engine)):
            seed_tasks(db)
        engine.dispose()
        env = {
            **os.environ,
            "DFACTORY_DATABASE_URL": self.database_url,
            "DFACTORY_REDIS_URL": f"redis://127.0.0.1:{redis_port}/0",
            "DFACTORY_STORAGE_DIR": str(self.storage_dir),
            "DFACTORY_SECRET_KEY": self.secret_key,
            "DFACTORY_ENVIRONMENT": "development",
        }
        log = open(self.root / "api.log", "wb")  # noqa: SIM115 - the child owns it
        self.processes["api"] = subprocess.Popen(
            [sys.executable, "-m", "cli", "api", "--port", str(api_port)],
            env=env,
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
        log.close()
        self.url = f"http://127.0.0.1:{api_port}"
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.processes["api"].poll() is not None:
                raise RuntimeError(f"the API exited: {self.log()}")
            with contextlib.suppress(httpx.HTTPError):
                httpx.get(f"{self.url}/api/health", timeout=2.0)
                return
            time.sleep(0.2)
        raise RuntimeError(f"the API did not answer in {READY_TIMEOUT_S:.0f} s: {self.log()}")

    def log(self, tail_chars: int = 2000) -> str:
        path = self.root / "api.log"
        return path.read_text(errors="replace")[-tail_chars:] if path.exists() else ""

    def stop(self) -> None:
        api = self.processes.get("api")
        if api is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(api.pid, signal.SIGTERM)
            try:
                api.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(api.pid, signal.SIGKILL)
                api.wait()
        redis = self.processes.get("redis")
        if redis is not None:
            redis.terminate()
            try:
                redis.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                redis.kill()
                redis.wait()


def _labeler_tokens(database_url: str, count: int) -> list[str]:
    """``count`` labeler accounts, each with an API token (they never sign in with a
    password, so none is hashed: that would be most of the setup time)."""
    from backend.auth import service as auth_service
    from backend.auth.models import Role, User
    from backend.db import make_engine, make_session_factory, session_scope

    engine = make_engine(database_url)
    tokens = []
    for db in session_scope(make_session_factory(engine)):
        for k in range(count):
            user = User(
                username=f"replay-labeler-{k:03d}",
                display_name=f"Replay labeler {k}",
                password_hash="!",
                roles=[Role.labeler.value],
            )
            db.add(user)
            db.flush()
            raw, _ = auth_service.create_api_token(db, user, "replay bench")
            tokens.append(raw)
    engine.dispose()
    return tokens


async def open_replay(
    client: httpx.AsyncClient, episode_id: str, *, with_model: bool = True
) -> tuple[float, int]:
    """What a browser without a cache fetches to open a replay: the model, then the payload
    (``with_model=False``: the payload only, as once the model is cached). Returns
    (milliseconds, payload bytes as sent).

    Raises:
        httpx.HTTPStatusError: for a refused request.
    """
    started = time.perf_counter()
    if with_model:
        model = await client.get("/api/replay/model")
        model.raise_for_status()
    size = 0
    async with client.stream("GET", f"/api/episodes/{episode_id}/replay") as res:
        res.raise_for_status()
        async for chunk in res.aiter_raw():
            size += len(chunk)
    return (time.perf_counter() - started) * 1000.0, size


async def _viewers(
    url: str, tokens: list[str], episode_id: str, opens: int, with_model: bool
) -> tuple[list[float], list[str]]:
    go = asyncio.Event()
    latencies: list[float] = []
    errors: list[str] = []

    async def viewer(token: str) -> None:
        headers = {"Authorization": f"Bearer {token}", "Accept-Encoding": "gzip"}
        async with httpx.AsyncClient(base_url=url, headers=headers, timeout=60.0) as client:
            await client.get("/api/auth/me")  # connection open before the start
            await go.wait()
            for _ in range(opens):
                try:
                    ms, _ = await open_replay(client, episode_id, with_model=with_model)
                    latencies.append(ms)
                except httpx.HTTPError as exc:
                    errors.append(f"{type(exc).__name__}: {exc}")

    tasks = [asyncio.create_task(viewer(token)) for token in tokens]
    await asyncio.sleep(0.5)
    go.set()
    await asyncio.gather(*tasks)
    return latencies, errors


def _build_in_process(path: Path, root: Path, repeats: int = 20) -> dict[str, float]:
    store = ReplayStore(root)
    started = time.perf_counter()
    built = store.ensure("bench", path)
    cold = (time.perf_counter() - started) * 1000.0
    warm = []
    for _ in range(repeats):
        started = time.perf_counter()
        store.payload(store.ensure("bench", path), blind=False, gzipped=True)
        warm.append((time.perf_counter() - started) * 1000.0)
    raw = len(store.payload(built, blind=False, gzipped=False))
    return {
        "build_cold_ms": round(cold, 1),
        "build_warm_ms": round(float(np.median(warm)), 3),
        "payload_raw_bytes": raw,
    }


def _browser_first_frame(stack: ApiStack, episode_id: str, runs: int = 3) -> list[float]:
    """Navigation → first rendered frame of the replay page in [ms], empty cache each run."""
    from playwright.sync_api import sync_playwright

    from backend.auth import service as auth_service
    from backend.auth.models import Role
    from backend.db import make_engine, make_session_factory, session_scope

    engine = make_engine(stack.database_url)
    for db in session_scope(make_session_factory(engine)):
        auth_service.create_user(
            db, username="replay-browser", password=BROWSER_PASSWORD, roles=[Role.labeler.value]
        )
    engine.dispose()
    times = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, args=["--headless", "--no-sandbox", "--disable-gpu"]
        )
        try:
            for _ in range(runs):
                context = browser.new_context(viewport={"width": 1366, "height": 768})
                page = context.new_page()
                page.goto(f"{stack.url}/")
                page.fill("input[name=username]", "replay-browser")
                page.fill("input[name=password]", BROWSER_PASSWORD)
                page.click("button[type=submit]")
                page.wait_for_function("() => document.querySelector('#who')?.textContent")
                page.goto(f"{stack.url}/episodes/{episode_id}/replay")
                page.wait_for_function(
                    "() => window.dfactoryReplay?.player?.timing.firstFrameMs > 0",
                    timeout=30_000,
                )
                times.append(
                    page.evaluate("() => window.dfactoryReplay.player.timing.firstFrameMs")
                )
                context.close()
        finally:
            browser.close()
    return times


def _percentile(values: list[float], q: float) -> float:
    return round(float(np.percentile(values, q)), 1) if values else float("nan")


def run_replay_benchmark(
    viewers: int = 50,
    *,
    opens: int = 4,
    duration_s: float = 60.0,
    browser: bool = False,
) -> dict[str, Any]:
    """Run the benchmark and return its result object (see the module docstring).

    Args:
        viewers: labelers opening the replay at the same moment.
        opens: replays each labeler opens, one after another.
        duration_s: length of the recorded episode in [s].
        browser: also time the replay page in Chromium (needs Playwright).
    """
    probe_before = machine_probe_us()
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-replay-") as tmp:
        root = Path(tmp)
        stack = ApiStack(root)
        started = time.perf_counter()
        episode = record_scripted_episode(
            stack.storage_dir, uuid.uuid4().hex, duration_s=duration_s
        )
        record_s = time.perf_counter() - started
        in_process = _build_in_process(episode.file.path, root / "probe")
        try:
            stack.start()
            from backend.db import make_engine, make_session_factory, session_scope

            engine = make_engine(stack.database_url)
            for db in session_scope(make_session_factory(engine)):
                episode_id = register_episode(db, stack.storage_dir, episode)
            engine.dispose()
            tokens = _labeler_tokens(stack.database_url, viewers)

            async def single(count: int) -> list[tuple[float, int]]:
                headers = {"Authorization": f"Bearer {tokens[0]}"}
                async with httpx.AsyncClient(base_url=stack.url, headers=headers) as client:
                    await client.get("/api/auth/me")
                    return [await open_replay(client, episode_id) for _ in range(count)]

            cold_ms, payload_bytes = asyncio.run(single(1))[0]
            warm = asyncio.run(single(10))
            api_pid = stack.processes["api"].pid

            def crowd(with_model: bool) -> tuple[list[float], list[str], float, float]:
                cpu_before = cpu_seconds(api_pid)
                wall_before = time.perf_counter()
                latencies, errors = asyncio.run(
                    _viewers(stack.url, tokens, episode_id, opens, with_model)
                )
                wall = time.perf_counter() - wall_before
                return latencies, errors, wall, cpu_seconds(api_pid) - cpu_before

            latencies, errors, wall, cpu = crowd(with_model=True)
            cached, cached_errors, _, cached_cpu = crowd(with_model=False)
            errors += cached_errors
            first_frames = _browser_first_frame(stack, episode_id) if browser else []
        finally:
            stack.stop()
    result: dict[str, Any] = {
        "viewers": viewers,
        "opens": len(latencies),
        "episode_s": duration_s,
        "frame_count": episode.file.frame_count,
        "file_bytes": episode.file.bytes,
        "record_s": round(record_s, 2),
        **in_process,
        "payload_bytes": payload_bytes,
        "open_cold_ms": round(cold_ms, 1),
        "open_warm_ms": round(float(np.median([ms for ms, _ in warm])), 2),
        "replay_open_p50_ms": _percentile(latencies, 50),
        "replay_open_p99_ms": _percentile(latencies, 99),
        "replay_open_max_ms": _percentile(latencies, 100),
        "opens_per_s": round(len(latencies) / wall, 1),
        "cpu_s_per_open": round(cpu / max(1, len(latencies)), 5),
        "cpu_cores_api": round(cpu / wall, 2),
        "cached_model_open_p50_ms": _percentile(cached, 50),
        "cached_model_open_p99_ms": _percentile(cached, 99),
        "cached_model_cpu_s_per_open": round(cached_cpu / max(1, len(cached)), 5),
        "errors": len(errors),
        "error_samples": errors[:3],
        "cpu_count": os.cpu_count(),
    }
    if browser:
        result["browser_first_frame_ms"] = [round(t) for t in first_frames]
    result["machine_probe_us"] = [probe_before, machine_probe_us()]
    return result
