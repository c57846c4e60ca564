"""``dfactory bench viewer``: how many concurrent 3D views viewer processes serve at ≥ 30 Hz.

A private Redis, ``viewers`` real viewer processes and a publisher that sends every robot's
state at the fleet's 50 Hz (recorded from a simulated robot in motion, so every frame moves
the arms). ``clients`` scripted viewers, spread over worker processes, connect with tickets
straight to the viewers (round robin) and count the frames that move their robot. A view
"keeps up" when it gets at least 30 such frames per second over the measured window.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import redis
from websockets.asyncio.client import connect
from websockets.typing import Subprotocol

from kit.redis import free_port, start_redis_server
from sim_fleet import bus
from viewer import registry, tickets, wire

STATE_HZ = 50.0
TARGET_FPS = 30.0


def _recorded_states(n_frames: int = 250) -> list[dict[str, Any]]:
    """States of one robot whose left gripper circles and whose right one bobs, at 50 Hz."""
    from sim_fleet.world import World

    world = World(1)
    world.reset(0, "pick_place", seed=1)
    home = world.frame(0).ee_pos.copy()
    states = []
    for k in range(n_frames):
        phase = 2 * np.pi * k / n_frames
        world.set_pose_target(
            0, "left", home[0] + 0.08 * np.array([np.cos(phase), np.sin(phase), 0])
        )
        world.set_pose_target(0, "right", home[1] + np.array([0.0, 0.0, 0.06 * np.sin(phase)]))
        world.step()
        f = world.frame(0)
        states.append(
            {
                "state": "teleop",
                "episode_id": "bench",
                "qpos": f.qpos.tolist(),
                "ee_pos": f.ee_pos.ravel().tolist(),
                "ee_quat": f.ee_quat.ravel().tolist(),
                "target_pos": f.target_pos.ravel().tolist(),
                "target_quat": f.target_quat.ravel().tolist(),
                "gripper": f.gripper.tolist(),
                "object_pos": f.object_pos.ravel().tolist(),
                "object_quat": f.object_quat.ravel().tolist(),
                "clamped": f.clamped.tolist(),
            }
        )
    return states


def _publish(client: redis.Redis, robots: int, stop: threading.Event) -> None:
    states = _recorded_states()
    period = 1.0 / STATE_HZ
    next_t = time.perf_counter()
    k = 0
    while not stop.is_set():
        pipe = client.pipeline(transaction=False)
        for r in range(robots):
            rid = bus.robot_id(0, r)
            # Robots out of phase, so their frames differ.
            body = {
                **states[(k + 17 * r) % len(states)],
                "robot_id": rid,
                "seq": k,
                "t_s": k * period,
            }
            pipe.publish(bus.state_channel(rid), bus.encode_state(body))
        pipe.execute()
        k += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.perf_counter()))


async def _one_view(url: str, start_s: float, end_s: float) -> dict[str, Any]:
    frames, lags = 0, []
    async with connect(
        url, subprotocols=[Subprotocol(wire.subprotocol())], max_size=None, compression=None
    ) as ws:
        await ws.send(wire.camera_message())
        while (now := time.time()) < end_s:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=end_s - now)
            except TimeoutError:
                break
            assert isinstance(frame, bytes)
            body = wire.decode_frame(frame)
            if now < start_s or "/robot/box" not in wire.updated_nodes(body):
                continue
            frames += 1
            # perf_counter is the machine's monotonic clock, shared by every process here.
            lags.append((time.perf_counter() - float(body["timestampSec"])) * 1000.0)
    return {"fps": frames / (end_s - start_s), "lag_ms": statistics.median(lags) if lags else None}


def _client_group(urls: list[str], start_s: float, end_s: float) -> dict[str, Any]:
    async def run() -> list[dict[str, Any]]:
        results = await asyncio.gather(
            *(_one_view(u, start_s, end_s) for u in urls), return_exceptions=True
        )
        return [r if isinstance(r, dict) else {"fps": 0.0, "error": repr(r)} for r in results]

    views = asyncio.run(run())
    return {"views": views, "cpu_s": time.process_time()}


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@contextlib.contextmanager
def _viewers(
    redis_url: str, secret: str, count: int
) -> Iterator[list[tuple[str, subprocess.Popen[bytes]]]]:
    client = redis.Redis.from_url(redis_url)
    env = {**os.environ, "DFACTORY_REDIS_URL": redis_url, "DFACTORY_SECRET_KEY": secret}
    started = []
    try:
        for _ in range(count):
            port = free_port()
            argv = [sys.executable, "-m", "cli", "viewer", "--host", "127.0.0.1"]
            proc = subprocess.Popen(
                [*argv, "--port", str(port)], env=env, stdout=subprocess.DEVNULL
            )
            started.append((f"ws://127.0.0.1:{port}", proc))
        deadline = time.monotonic() + 60
        for url, proc in started:
            while not client.hexists(registry.REGISTRY_KEY, url):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"viewer {url} did not start")
                time.sleep(0.05)
        yield started
    finally:
        for _, proc in started:
            proc.send_signal(signal.SIGTERM)
        for _, proc in started:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        client.close()


def run_viewer_benchmark(
    clients: int,
    *,
    viewers: int = 1,
    robots: int = 4,
    seconds: float = 10.0,
    warmup_s: float = 4.0,
    client_processes: int = 2,
) -> dict[str, Any]:
    """Serve ``clients`` views of ``robots`` robots from ``viewers`` processes; see the module."""
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-viewer-") as tmp:
        port = free_port()
        redis_proc = start_redis_server(port, Path(tmp))
        redis_url = f"redis://127.0.0.1:{port}/0"
        secret = secrets.token_urlsafe(24)  # this run's viewers and tickets only
        client = redis.Redis.from_url(redis_url)
        stop = threading.Event()
        publisher = threading.Thread(target=_publish, args=(client, robots, stop), daemon=True)
        try:
            with _viewers(redis_url, secret, viewers) as started:
                publisher.start()
                urls = [
                    f"{started[i % viewers][0]}/?ticket="
                    + tickets.mint(secret, bus.robot_id(0, i % robots), i, "watch", ttl_s=600)
                    for i in range(clients)
                ]
                groups = [urls[g::client_processes] for g in range(client_processes)]
                start_s = time.time() + warmup_s
                end_s = start_s + seconds
                with ProcessPoolExecutor(client_processes, mp_context=get_context("spawn")) as pool:
                    futures = [pool.submit(_client_group, g, start_s, end_s) for g in groups if g]
                    time.sleep(max(0.0, start_s - time.time()))
                    cpu_before = [_cpu_s(p.pid) for _, p in started]
                    time.sleep(max(0.0, end_s - time.time()))
                    cpu_after = [_cpu_s(p.pid) for _, p in started]
                    groups_done = [f.result() for f in futures]
                    views = [v for g in groups_done for v in g["views"]]
        finally:
            stop.set()
            publisher.join(timeout=5)
            client.close()
            redis_proc.terminate()
            redis_proc.wait(timeout=10)
    fps = sorted(v["fps"] for v in views)
    lags = [v["lag_ms"] for v in views if v.get("lag_ms") is not None]
    return {
        "clients": clients,
        "viewers": viewers,
        "robots": robots,
        "seconds": seconds,
        "state_hz": STATE_HZ,
        "fps_min": round(fps[0], 1),
        "fps_p10": round(fps[int(0.1 * (len(fps) - 1))], 1),
        "fps_median": round(statistics.median(fps), 1),
        "views_at_30hz": sum(f >= TARGET_FPS for f in fps),
        "all_at_30hz": fps[0] >= TARGET_FPS,
        "send_lag_ms_median": round(statistics.median(lags), 1) if lags else None,
        "viewer_cpu_percent": [
            round(100 * (b - a) / seconds, 1) for a, b in zip(cpu_before, cpu_after, strict=True)
        ],
        # The clients run on the same machine; their CPU is what the viewers could not use.
        "client_cpu_percent": round(
            100 * sum(g["cpu_s"] for g in groups_done) / (seconds + warmup_s), 1
        ),
        "errors": sum("error" in v for v in views),
        "machine_cpus": os.cpu_count(),
    }
