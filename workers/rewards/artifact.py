"""The files of a reward artifact, ``artifacts/rewards/{id}/``:

    rewards.parquet   one row per frame of every episode with a track: episode_id,
                      frame_index, t_s [s], r_prog, r; sorted by episode, so a reader that
                      filters on episode_id skips the other row groups
    manifest.json     what produced it: the task or dataset, the weights version and
                      weights, the shaping parameters, and per episode R, its breakdown,
                      its rating and the ids of the labels used (the label snapshot)
    *.png             the plots (``workers.rewards.plots``)

The artifact id is derived from the job id, so every attempt of a job writes the same
artifact and a re-run replaces what an interrupted attempt left (``workers.datasets.publish``
does the staging, fsync and rename).
"""

from __future__ import annotations

import hashlib
import json
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FORMAT = "dfactory.rewards/1"
REWARDS_SUBDIR = "rewards"
ROW_GROUP_ROWS = 65_536
_NAMESPACE = uuid.UUID("0b7f3e52-91c4-4d8a-a3f6-5e2c7d9b1a08")
SCHEMA = pa.schema(
    [
        pa.field("episode_id", pa.string()),
        pa.field("frame_index", pa.int32()),
        pa.field("t_s", pa.float64()),
        pa.field("r_prog", pa.float64()),
        pa.field("r", pa.float64()),
    ]
)


def artifact_id_for(job_id: str) -> str:
    """The id of the job's reward artifact: the same for every attempt of the job."""
    return str(uuid.uuid5(_NAMESPACE, job_id))


@dataclass(frozen=True)
class EpisodeTrack:
    """One episode's per-frame reward: frame_index, t_s [s], r_prog and r, each (T,)."""

    episode_id: str
    frame_index: np.ndarray
    t_s: np.ndarray
    r_prog: np.ndarray
    r: np.ndarray


def write_rewards_parquet(path: Path, tracks: Sequence[EpisodeTrack]) -> int:
    """Write the tracks, sorted by episode id, in row groups of about `ROW_GROUP_ROWS`;
    returns the number of rows."""
    writer = pq.ParquetWriter(path, SCHEMA, compression="zstd")
    pending: list[pa.Table] = []
    pending_rows = rows = 0

    def flush() -> None:
        nonlocal pending, pending_rows
        if pending:
            table = pa.concat_tables(pending)
            writer.write_table(table, row_group_size=max(table.num_rows, 1))
            pending, pending_rows = [], 0

    try:
        for track in sorted(tracks, key=lambda t: t.episode_id):
            n = int(track.t_s.shape[0])
            pending.append(
                pa.Table.from_pydict(
                    {
                        "episode_id": pa.array([track.episode_id] * n, pa.string()),
                        "frame_index": pa.array(track.frame_index.astype(np.int32)),
                        "t_s": pa.array(track.t_s.astype(np.float64)),
                        "r_prog": pa.array(track.r_prog.astype(np.float64)),
                        "r": pa.array(track.r.astype(np.float64)),
                    },
                    schema=SCHEMA,
                )
            )
            pending_rows += n
            rows += n
            if pending_rows >= ROW_GROUP_ROWS:
                flush()
        flush()
        if rows == 0:
            writer.write_table(SCHEMA.empty_table())
    finally:
        writer.close()
    return rows


def snapshot_digest(episodes: Sequence[dict[str, Any]]) -> str:
    """sha256 of every episode's label ids and weights version: the whole label snapshot."""
    body = json.dumps(
        sorted((e["episode_id"], e["snapshot_hash"]) for e in episodes), separators=(",", ":")
    )
    return hashlib.sha256(body.encode()).hexdigest()


def write_manifest(path: Path, manifest: dict[str, Any]) -> None:
    path.write_text(json.dumps(manifest, indent=1, sort_keys=False, allow_nan=False) + "\n")
