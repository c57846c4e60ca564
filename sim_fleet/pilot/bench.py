"""``dfactory bench pilot``: one policy runner driving N deployed robots of a real shard.

A private Redis, one shard process (``dfactory fleet``) recording policy episodes, the
robots deployed in ``fleet:deployments`` with ``load_policy`` as a deploy does, and the
runner in a process of its own (spawned, so its CPU time is its own). After a warm-up the
runner's samples are kept for the measured seconds: inference wall time per batched
``act``, robots per batch, chunk staleness, commands sent, its CPU time.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import redis

from sim_fleet import bus
from sim_fleet.bench import machine_probe_us
from sim_fleet.pilot import deployments
from sim_fleet.pilot.deployments import Deployment

CHECKPOINT = "artifacts/policies/bench"
WARMUP_S = 3.0


def run_pilot_benchmark(
    robots: int,
    seconds: float,
    policy: Path | None = None,
    task: str = "pick_place",
    command_hz: float = 100.0,
) -> dict[str, Any]:
    """Run the benchmark (module docstring); ``policy`` is a policy folder (the scripted
    expert when None). Returns the JSON object ``dfactory bench pilot`` prints."""
    from kit.redis import free_port, start_redis_server

    probe_before = machine_probe_us()
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-pilot-") as tmp:
        storage = Path(tmp) / "storage"
        folder = storage / CHECKPOINT
        if policy is None:
            folder.mkdir(parents=True)
            (folder / "config.json").write_text(json.dumps({"baseline": "expert"}))
        else:
            shutil.copytree(policy, folder)
        port = free_port()
        server = start_redis_server(port, Path(tmp) / "redis")
        url = f"redis://127.0.0.1:{port}/0"
        env = {**os.environ, "DFACTORY_REDIS_URL": url, "DFACTORY_STORAGE_DIR": str(storage)}
        shard = subprocess.Popen(
            [sys.executable, "-m", "cli", "fleet", "--robots", str(robots)], env=env
        )
        try:
            result = _measure(url, storage, robots, seconds, task, command_hz)
        finally:
            shard.terminate()
            shard.wait(timeout=30)
            server.terminate()
            server.wait()
    return {
        "robots": robots,
        "policy": "expert" if policy is None else str(policy),
        **result,
        "machine_probe_us": [probe_before, machine_probe_us()],
    }


def _measure(
    url: str, storage: Path, robots: int, seconds: float, task: str, command_hz: float
) -> dict[str, Any]:
    client = redis.Redis.from_url(url)
    deadline = time.monotonic() + 60.0
    while client.hlen(bus.ROBOTS_KEY) < robots:
        if time.monotonic() > deadline:
            raise RuntimeError("the shard did not register its robots within 60 s")
        time.sleep(0.1)
    ids = sorted(e.robot_id for e in bus.decode_registry(client.hgetall(bus.ROBOTS_KEY)))
    entries = {
        rid: Deployment("bench", "bench", task, CHECKPOINT, f"pilot-{uuid.uuid4().hex}")
        for rid in ids
    }
    deployments.add(client, entries)
    for rid, entry in entries.items():
        load = {"policy_id": "bench", "version": "bench", "task": task}
        bus.send_control(client, rid, "load_policy", session=entry.session, **load)
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    runner = ctx.Process(
        target=_run_runner, args=(url, str(storage), robots, seconds, command_hz, results)
    )
    runner.start()
    out: dict[str, Any] = results.get(timeout=WARMUP_S + seconds + 120.0)
    runner.join(timeout=30)
    episodes = _finished_policy_episodes(client)
    client.close()
    return {**out, **episodes}


def _run_runner(
    url: str, storage: str, robots: int, seconds: float, command_hz: float, results: Any
) -> None:
    """The runner process: warm up, then keep every sample for ``seconds``."""
    import threading

    import torch

    from sim_fleet.pilot.runner import PilotRunner

    torch.set_num_threads(1)
    runner = PilotRunner(
        redis.Redis.from_url(url), Path(storage), capacity=robots, command_hz=command_hz
    )
    kept: dict[str, list[float]] = {"inference_ms": [], "staleness_ms": [], "batch_robots": []}
    measuring = threading.Event()
    publish = runner.stats

    def stats() -> dict[str, Any]:  # the runner resets its samples at each publish
        if measuring.is_set():
            for name, values in kept.items():
                values.extend(getattr(runner, name))
        return publish()

    runner.stats = stats  # type: ignore[method-assign]
    thread = threading.Thread(target=runner.run, kwargs={"max_s": WARMUP_S + seconds + 0.5})
    thread.start()
    time.sleep(WARMUP_S)
    runner.stats()  # drop the warm-up's samples
    measuring.set()
    wall0, cpu0, commands0 = time.perf_counter(), time.process_time(), runner.commands
    time.sleep(seconds)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    commands = runner.commands - commands0
    runner.stats()
    measuring.clear()
    driving = sum(runner._driven(r) for r in runner.robots.values())
    runner.stop_event.set()
    thread.join()

    def percentiles(name: str) -> list[float | None]:
        values = kept[name]
        if not values:
            return [None, None]
        return [round(float(v), 3) for v in np.percentile(values, [50, 99])]

    cores = cpu / wall
    inference, staleness = percentiles("inference_ms"), percentiles("staleness_ms")
    results.put(
        {
            "seconds": round(wall, 3),
            "robots_driven": driving,
            "batches": len(kept["inference_ms"]),
            "batch_robots_mean": round(float(np.mean(kept["batch_robots"])), 2)
            if kept["batch_robots"]
            else None,
            "inference_ms_p50": inference[0],
            "inference_ms_p99": inference[1],
            "staleness_ms_p50": staleness[0],
            "staleness_ms_p99": staleness[1],
            "commands_per_s": round(commands / wall, 1),
            "commands_per_robot_s": round(commands / wall / robots, 1),
            "runner_cpu_cores": round(cores, 3),
            "robots_per_runner_core": round(robots / cores, 1) if cores > 0 else None,
        }
    )


def _finished_policy_episodes(client: redis.Redis) -> dict[str, Any]:
    """Policy episodes ended during the run and how many of them succeeded."""
    ended = successes = 0
    for _id, fields in client.xrange(bus.EVENTS_STREAM):
        kind, event = bus.decode_event(fields)
        if kind == "episode_finished" and event.get("mode") == "policy":
            ended += 1
            successes += event.get("outcome") == "success"
    return {"episodes_ended": ended, "episodes_succeeded": successes}
