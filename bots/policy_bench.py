"""``dfactory bench policy``: training throughput and batched inference latency on this
machine, with the probe so numbers travel between machines.

Records a few bot demonstrations in process and builds their VN dataset (as ``dfactory
experiment bc`` does), trains each head for a fixed number of steps (samples per second of
wall time, validation and checkpoints included), then times `LoadedPolicy.act` on a batch of
``robots`` live frames from a `World` (ms per batch: what a fleet runner pays per re-plan).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bots.bc_experiment import record_dataset
from sim_fleet.bench import machine_probe_us
from sim_fleet.seeds import EVALUATION_SEED_START
from sim_fleet.world import World
from workers.datasets.training_view import load_training_frames
from workers.train.configuration import Head, PolicyConfig, TrainConfig
from workers.train.runtime import LoadedPolicy
from workers.train.trainer import default_threads, train


def _inference_ms(policy: LoadedPolicy, task: str, robots: int, repeats: int) -> list[float]:
    world = World(robots)
    for i in range(robots):
        world.reset(i, task, EVALUATION_SEED_START + i)
    frames = world.frame_batch(range(robots))
    names = [task] * robots
    torch.set_num_threads(default_threads())  # as the trainer and a fleet runner use
    policy.reset(robots)
    policy.act(frames, names)  # warm-up: first-call allocations are not the steady state
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        policy.act(frames, names)
        times.append((time.perf_counter() - started) * 1000.0)
    return times


def run_policy_bench(
    *,
    task: str = "pick_place",
    demos: int = 10,
    steps: int = 200,
    robots: int = 100,
    repeats: int = 20,
    heads: tuple[Head, ...] = ("chunk", "flow"),
    work_dir: Path | None = None,
) -> dict[str, Any]:
    """Train each head ``steps`` steps on ``demos`` demonstrations and time inference for a
    batch of ``robots``; returns the JSON summary (times in ms, throughput in samples/s)."""
    probe_before = machine_probe_us()
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-policy-") as scratch:
        root = work_dir or Path(scratch)
        dataset, facts = record_dataset(root, task, demos)
        frames = load_training_frames(dataset)
        results: dict[str, Any] = {}
        for head in heads:
            train_config = TrainConfig(steps=steps, device="cpu")
            started = time.perf_counter()
            cpu_started = time.process_time()
            result = train(PolicyConfig(head=head), train_config, frames, root / f"run-{head}")
            wall_s = time.perf_counter() - started
            cpu_s = time.process_time() - cpu_started
            policy = LoadedPolicy.load(result.checkpoint_dir, device="cpu")
            times = _inference_ms(policy, task, robots, repeats)
            results[head] = {
                "train_steps": result.steps_done,
                "batch_size": train_config.batch_size,
                "train_seconds": round(wall_s, 2),
                "train_cpu_seconds": round(cpu_s, 2),
                "train_samples_per_s": round(result.steps_done * train_config.batch_size / wall_s),
                "inference_ms_p50": round(float(np.percentile(times, 50)), 2),
                "inference_ms_p99": round(float(np.percentile(times, 99)), 2),
            }
    return {
        "task": task,
        "demos": demos,
        "dataset_frames": int(frames.episode_index.shape[0]),
        "robots_per_batch": robots,
        "torch_threads": default_threads(),
        "heads": results,
        "record_seconds": facts["record_seconds"],
        "machine_probe_us": [probe_before, machine_probe_us()],
    }
