"""Throughput of pure velocity normalization, for `dfactory bench vn`."""

from __future__ import annotations

import time

from workers.vn.params import VNParams
from workers.vn.selection import select_frames
from workers.vn.speed import task_statistics
from workers.vn_synthetic import mixed_style_demonstrations


def benchmark_pure_vn(n_episodes: int = 100, seed: int = 0) -> dict[str, float | int]:
    """Normalize `n_episodes` synthetic 50 Hz demonstrations and report the speed.

    Times the task statistics and the frame selection of every episode on the CPU clock of
    this process (`time.process_time`, all threads), so `pure_x_realtime` is episode-seconds
    normalized per CPU-second. Generating the episodes is not timed.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes!r}")
    episodes = mixed_style_demonstrations(n_episodes, seed=seed, rate_hz=50.0)
    params = VNParams()
    start = time.process_time()
    stats = task_statistics(episodes, params)
    for ep in episodes:
        select_frames(ep.t_s, ep.ee_pos, ep.gripper, stats, params)
    cpu_s = time.process_time() - start
    episode_s = sum(ep.duration_s for ep in episodes)
    return {
        "episodes": n_episodes,
        "episode_seconds": episode_s,
        "cpu_seconds": cpu_s,
        "pure_x_realtime": episode_s / cpu_s if cpu_s > 0 else float("inf"),
    }
