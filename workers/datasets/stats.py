"""Normalization statistics of a dataset, ``stats.json``, computed once when it is built.

For every statistics column of ``frames.parquet`` (`STATS_COLUMNS`: observations, actions,
task and subtask index, rewards) and each of its dimensions, over all frames of all
episodes: mean, std (population, ddof 0), min, max, q01 and q99 (the 1st and 99th
percentiles, linear interpolation) and count (the finite values; NaN rewards of frames
without a track are left out). Sums are taken in float64. Every statistic is a list with
one value per dimension (length 1 for a scalar column); a dimension without finite values
has null statistics. The file:

    {"format": "dfactory.dataset_stats/1", "frame_count": N,
     "columns": {name: {"mean": [...], "std": [...], "min": [...], "max": [...],
                        "q01": [...], "q99": [...], "count": [...]}}}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

STATS_FORMAT = "dfactory.dataset_stats/1"
STATS_FILE = "stats.json"
# Scalar columns with statistics; every observation.* and action.* column has them too.
SCALAR_STATS_COLUMNS = ("task_index", "subtask_index", "reward", "reward_prog")


def stats_columns(schema: pa.Schema) -> list[str]:
    """The columns of a frames.parquet schema that get statistics, in schema order."""
    return [
        name
        for name in schema.names
        if name.startswith(("observation.", "action.")) or name in SCALAR_STATS_COLUMNS
    ]


def column_block(column: pa.ChunkedArray) -> np.ndarray:
    """A frames.parquet column as one (N, d) array: fixed-size lists or scalars (d = 1)."""
    combined = column.combine_chunks()
    if pa.types.is_fixed_size_list(combined.type):
        width = combined.type.list_size
        return np.asarray(combined.flatten().to_numpy()).reshape(-1, width)
    return np.asarray(combined.to_numpy(zero_copy_only=False)).reshape(-1, 1)


def column_stats(block: np.ndarray) -> dict[str, list[Any]]:
    """Statistics of one (N, d) block, per dimension (module docstring)."""
    x = np.asarray(block, dtype=np.float64)
    finite = np.isfinite(x)
    count = finite.sum(axis=0)
    out: dict[str, list[Any]] = {k: [] for k in ("mean", "std", "min", "max", "q01", "q99")}
    for d in range(x.shape[1]):
        v = x[finite[:, d], d]
        if v.size == 0:
            for values in out.values():
                values.append(None)
            continue
        mean = v.mean(dtype=np.float64)
        q01, q99 = np.quantile(v, [0.01, 0.99])
        numbers = (mean, np.sqrt(np.mean((v - mean) ** 2)), v.min(), v.max(), q01, q99)
        for key, number in zip(out, numbers, strict=True):
            out[key].append(float(number))
    return {**out, "count": [int(c) for c in count]}


def dataset_stats(frames_path: Path) -> dict[str, Any]:
    """The statistics of a written frames.parquet, read one column at a time."""
    parquet = pq.ParquetFile(frames_path)
    columns = {
        name: column_stats(column_block(parquet.read(columns=[name]).column(0)))
        for name in stats_columns(parquet.schema_arrow)
    }
    return {
        "format": STATS_FORMAT,
        "frame_count": parquet.metadata.num_rows,
        "columns": columns,
    }


def write_stats(out_dir: Path) -> dict[str, Any]:
    """Compute the statistics of ``out_dir/frames.parquet`` into ``out_dir/stats.json``."""
    stats = dataset_stats(out_dir / "frames.parquet")
    (out_dir / STATS_FILE).write_text(json.dumps(stats, indent=1, allow_nan=False) + "\n")
    return stats
