"""Parquet files of a dataset: ``frames.parquet`` (one row per output frame) and
``episodes.parquet`` (one row per episode).

Array columns are fixed-size lists of float32, so a loader reads a column as one
(rows, width) block: ``np.stack(table["action.delta_pos"].to_numpy(zero_copy_only=False))``
or, without copies, ``column.combine_chunks().values.to_numpy().reshape(-1, width)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

# The version of a dataset folder's layout (manifest ``format``); bumped when columns change.
DATASET_FORMAT = "dfactory.vn_dataset/3"
# Earlier formats the readers still accept (see `workers.datasets.vn_dataset`).
READABLE_FORMATS = ("dfactory.vn_dataset/2", DATASET_FORMAT)
# Rows per row group: large enough to read fast, small enough to stream while writing.
ROW_GROUP_ROWS = 65_536
COMPRESSION = "zstd"


def fixed_list(values: np.ndarray) -> pa.FixedSizeListArray:
    """(N, W) array as a fixed-size-list column of W float32 per row."""
    flat = np.ascontiguousarray(values, dtype=np.float32).reshape(values.shape[0], -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel()), flat.shape[1])


def frames_schema(
    widths: Mapping[str, int], scalars: Mapping[str, pa.DataType] | None = None
) -> pa.Schema:
    """Schema of ``frames.parquet``: index columns, the per-frame scalars (``scalars``: name
    -> type, e.g. task_index int32), then one list column per array."""
    index = [
        pa.field("episode_id", pa.string()),
        pa.field("episode_index", pa.int32()),
        pa.field("frame_index", pa.int32()),
        pa.field("t_s", pa.float64()),
        pa.field("source_frame", pa.int32()),
        pa.field("source_t_s", pa.float64()),
    ]
    values = [pa.field(name, kind) for name, kind in (scalars or {}).items()]
    arrays = [pa.field(name, pa.list_(pa.float32(), width)) for name, width in widths.items()]
    return pa.schema(index + values + arrays)


class FramesWriter:
    """Streams episodes into ``frames.parquet``, ``ROW_GROUP_ROWS`` rows per row group."""

    def __init__(
        self,
        path: Path,
        widths: Mapping[str, int],
        scalars: Mapping[str, pa.DataType] | None = None,
    ) -> None:
        self.schema = frames_schema(widths, scalars)
        self._widths = dict(widths)
        self._writer = pq.ParquetWriter(path, self.schema, compression=COMPRESSION)
        self._pending: list[pa.Table] = []
        self._pending_rows = 0
        self.rows = 0

    def write_episode(
        self,
        episode_id: str,
        episode_index: int,
        out_t_s: np.ndarray,
        source_frames: np.ndarray,
        source_t_s: np.ndarray,
        arrays: Mapping[str, np.ndarray],
    ) -> None:
        """Append one episode's N output frames; every array has N rows (scalars: (N,),
        arrays: (N, width))."""
        n = int(out_t_s.shape[0])
        columns: dict[str, Any] = {
            "episode_id": pa.array([episode_id] * n, pa.string()),
            "episode_index": pa.array(np.full(n, episode_index, dtype=np.int32)),
            "frame_index": pa.array(np.arange(n, dtype=np.int32)),
            "t_s": pa.array(out_t_s.astype(np.float64)),
            "source_frame": pa.array(source_frames.astype(np.int32)),
            "source_t_s": pa.array(source_t_s.astype(np.float64)),
        }
        for name in self.schema.names[len(columns) :]:
            if name in self._widths:
                columns[name] = fixed_list(arrays[name])
            else:
                columns[name] = pa.array(arrays[name], self.schema.field(name).type)
        self._pending.append(pa.Table.from_pydict(columns, schema=self.schema))
        self._pending_rows += n
        self.rows += n
        if self._pending_rows >= ROW_GROUP_ROWS:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            table = pa.concat_tables(self._pending)
            self._writer.write_table(table, row_group_size=max(table.num_rows, 1))
            self._pending, self._pending_rows = [], 0

    def close(self) -> None:
        self._flush()
        self._writer.close()

    def __enter__(self) -> FramesWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def write_rows(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write plain per-episode records (str, int, float values) as one parquet table."""
    pq.write_table(pa.Table.from_pylist(list(rows)), path, compression=COMPRESSION)
