"""Throughput of the whole VN job path, for `dfactory bench vn`.

Records synthetic demonstrations as real MCAP files (not timed), then times
`build_vn_dataset` on them: reading every file, the task statistics, frame selection,
the training arrays, the parquet files, the variance and the report figure.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from workers.datasets.synthetic import record_synthetic_episodes
from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
from workers.vn import VNParams


def benchmark_vn_job(n_episodes: int = 100, seed: int = 0) -> dict[str, float | int]:
    """Build a VN dataset from `n_episodes` recorded 50 Hz episodes and report the speed.

    `job_x_realtime` is episode-seconds per CPU-second of this process (`time.process_time`,
    all threads) spent in `build_vn_dataset`.
    """
    if n_episodes < 2:
        raise ValueError(f"n_episodes must be >= 2, got {n_episodes!r}")
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-vn-") as tmp:
        root = Path(tmp)
        files = record_synthetic_episodes(root / "episodes", n_episodes, seed=seed)
        sources = [EpisodeSource(f.episode_id, f.path) for f in files]
        out_dir = root / "dataset"
        out_dir.mkdir()
        start_cpu, start_wall = time.process_time(), time.perf_counter()
        build = build_vn_dataset(
            sources, VNParams(), out_dir, name="bench", task="synthetic", dataset_id="bench"
        )
        cpu_s = time.process_time() - start_cpu
        wall_s = time.perf_counter() - start_wall
        dataset_bytes = sum(p.stat().st_size for p in out_dir.iterdir())
        file_bytes = sum(f.bytes for f in files)
    return {
        "episodes": build.episode_count,
        "episode_seconds": build.episode_seconds,
        "source_bytes": file_bytes,
        "frames_out": build.frame_count,
        "dataset_bytes": dataset_bytes,
        "cpu_seconds": cpu_s,
        "wall_seconds": wall_s,
        "job_x_realtime": build.episode_seconds / cpu_s if cpu_s > 0 else float("inf"),
    }
