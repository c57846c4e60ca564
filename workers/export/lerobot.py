"""A built dataset folder in LeRobot's v3.0 layout: `write_lerobot_dataset`.

The export reads a ``dfactory.vn_dataset`` folder (`load_training_frames`; VN or raw-rate
selection, as it was built) and writes what ``LeRobotDataset(repo_id, root=out_dir)``
loads:

    meta/info.json                           codebase_version v3.0, fps, features, totals,
                                             data_path / video_path templates
    meta/stats.json                          per feature: min, max, mean, std, q01, q99, count
    meta/tasks.parquet                       task (the pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet one row per episode: episode_index, tasks,
                                             length, data/chunk_index, data/file_index,
                                             dataset_from_index, dataset_to_index,
                                             meta/episodes/chunk_index, .../file_index, and
                                             the factory's episode_id, mode, tutor_id, R
    data/chunk-CCC/file-FFF.parquet          one row per frame, whole episodes per file,
                                             a new file past `DATA_FILE_SIZE_MB`

Features, named as LeRobot names them: ``observation.state`` (joint positions, both hands'
positions and quaternions, gripper openings), ``observation.environment_state`` (the
objects' positions and quaternions, when the task has objects), ``action`` (both hands'
commanded target positions and quaternions, gripper commands), ``timestamp`` [s],
``frame_index``, ``episode_index``, ``index``, ``task_index``; and the factory's extras:
``next.reward`` (the shaped per-frame reward, NaN where an episode has no track; only with a
reward artifact), ``intervention`` (bool, True while a supervisor drove) and
``subtask_index``. With ``videos`` (`workers.export.videos`), each camera is rendered from
the recorded states at the dataset's rate into ``videos/observation.images.{camera}/…mp4``,
declared as a ``video`` feature, and meta/episodes gains each episode's
``videos/{key}/chunk_index``, ``file_index``, ``from_timestamp`` and ``to_timestamp``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from workers.datasets.stats import column_stats
from workers.datasets.training_view import TrainingFrames, load_training_frames
from workers.export.videos import (
    VIDEO_FILE_SIZE_MB,
    VIDEO_PATH,
    DatasetVideos,
    WrittenVideos,
    write_dataset_videos,
)

__all__ = [
    "CODEBASE_VERSION",
    "DATA_PATH",
    "EPISODES_PATH",
    "DatasetVideos",
    "LeRobotExport",
    "write_lerobot_dataset",
]

# LeRobot's v3.0 constants (lerobot/datasets/utils.py).
CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
CHUNK_FILE_PATTERN = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE_PATTERN + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE_PATTERN + ".parquet"

# (feature, its source columns in frames.parquet order); a missing column is left out.
STATE_COLUMNS = (
    "observation.qpos",
    "observation.ee_pos",
    "observation.ee_quat",
    "observation.gripper",
)
ENVIRONMENT_COLUMNS = ("observation.object_pos", "observation.object_quat")
ACTION_COLUMNS = ("action.target_pos", "action.target_quat", "action.gripper")
_HANDS = ("left", "right")


@dataclass(frozen=True)
class LeRobotExport:
    """What `write_lerobot_dataset` wrote."""

    out_dir: Path
    episode_count: int
    frame_count: int
    fps: int
    features: dict[str, dict[str, Any]]
    data_files: list[str]
    video_files: list[str]


def _dimension_names(column: str, width: int, frames: TrainingFrames) -> list[str]:
    """Names of one column's dimensions, e.g. ``left_ee_x`` or ``cube_qw``."""
    joints = list(frames.manifest.get("joint_names", []))
    objects = frames.object_names
    axes, quat = ("x", "y", "z"), ("qw", "qx", "qy", "qz")
    match column:
        case "observation.qpos" if len(joints) == width:
            return joints
        case "observation.ee_pos" | "action.target_pos":
            return [f"{h}_{column.split('.')[0][:3]}_{a}" for h in _HANDS for a in axes]
        case "observation.ee_quat" | "action.target_quat":
            return [f"{h}_{column.split('.')[0][:3]}_{q}" for h in _HANDS for q in quat]
        case "observation.gripper" | "action.gripper":
            return [f"{h}_gripper" for h in _HANDS]
        case "observation.object_pos" if len(objects) * 3 == width:
            return [f"{o}_{a}" for o in objects for a in axes]
        case "observation.object_quat" if len(objects) * 4 == width:
            return [f"{o}_{q}" for o in objects for q in quat]
    return [f"{column}_{d}" for d in range(width)]


def _vector(frames: TrainingFrames, columns: Sequence[str]) -> tuple[np.ndarray, list[str]] | None:
    """The columns side by side as one (N, d) float32 block, and its dimension names."""
    present = [c for c in columns if c in frames.columns and frames.columns[c].shape[1] > 0]
    if not present:
        return None
    blocks = [frames.columns[c] for c in present]
    names = [
        n
        for c, b in zip(present, blocks, strict=True)
        for n in _dimension_names(c, b.shape[1], frames)
    ]
    return np.concatenate(blocks, axis=1).astype(np.float32), names


def _fps(frames: TrainingFrames) -> int:
    rate_hz = 1.0 / frames.frame_period_s
    fps = round(rate_hz)
    if fps < 1 or not math.isclose(rate_hz, fps, rel_tol=1e-6):
        raise ValueError(
            f"the dataset's rate is {rate_hz:g} Hz; LeRobot needs a whole number of frames per "
            "second (rebuild the dataset with an integer vn.rate_hz)"
        )
    return fps


def _frame_columns(
    frames: TrainingFrames,
) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
    """Every exported per-frame column (N rows) and its LeRobot feature entry."""
    n = frames.frame_count
    columns: dict[str, np.ndarray] = {}
    features: dict[str, dict[str, Any]] = {}
    for key, sources in (
        ("observation.state", STATE_COLUMNS),
        ("observation.environment_state", ENVIRONMENT_COLUMNS),
        ("action", ACTION_COLUMNS),
    ):
        found = _vector(frames, sources)
        if found is not None:
            columns[key], names = found
            features[key] = {"dtype": "float32", "shape": [len(names)], "names": names}
    scalars: dict[str, tuple[np.ndarray, str]] = {
        "timestamp": (frames.frame_index * frames.frame_period_s, "float32"),
        "frame_index": (frames.frame_index, "int64"),
        "episode_index": (frames.episode_index, "int64"),
        "index": (np.arange(n), "int64"),
        "task_index": (frames.columns["task_index"][:, 0], "int64"),
    }
    if "reward" in frames.columns:
        scalars["next.reward"] = (frames.columns["reward"][:, 0], "float32")
    flags = frames.intervention if frames.intervention is not None else np.zeros(n, bool)
    scalars["intervention"] = (flags, "bool")
    if "subtask_index" in frames.columns:
        scalars["subtask_index"] = (frames.columns["subtask_index"][:, 0], "int64")
    for key, (values, dtype) in scalars.items():
        columns[key] = np.asarray(values).astype(dtype)
        features[key] = {"dtype": dtype, "shape": [1], "names": None}
    return columns, features


def _arrow_column(values: np.ndarray) -> pa.Array:
    if values.ndim == 2:
        return pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), values.shape[1])
    return pa.array(values)


def _file_of_episodes(counts: Sequence[int], bytes_per_frame: int) -> list[int]:
    """The data file number of each episode (frame counts ``counts``): whole episodes, a new
    file once one would pass `DATA_FILE_SIZE_MB` (as LeRobot rolls its files)."""
    limit = DATA_FILE_SIZE_MB * 2**20
    files, current, size = [], 0, 0
    for count in counts:
        episode_bytes = count * bytes_per_frame
        if size and size + episode_bytes > limit:
            current, size = current + 1, 0
        files.append(current)
        size += episode_bytes
    return files


def _location(file_number: int) -> dict[str, int]:
    return {"chunk_index": file_number // CHUNKS_SIZE, "file_index": file_number % CHUNKS_SIZE}


def _write_tasks(path: Path, tasks: Sequence[str]) -> None:
    """tasks.parquet as pandas writes a frame indexed by task: LeRobot looks tasks up with
    ``tasks.loc[task].task_index``, so the index metadata must say which column it is."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), pa.int64()),
            "__index_level_0__": pa.array(list(tasks), pa.string()),
        }
    ).replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, path)


def _stats(
    columns: Mapping[str, np.ndarray], features: Mapping[str, dict[str, Any]]
) -> dict[str, Any]:
    """LeRobot's stats.json: per feature and statistic, one value per dimension; count is
    the number of frames with a finite value."""
    out: dict[str, Any] = {}
    for key in features:
        block = np.asarray(columns[key], dtype=np.float64).reshape(columns[key].shape[0], -1)
        stats = column_stats(block)
        stats["count"] = [int(max(stats["count"], default=0))]
        out[key] = stats
    return out


def write_lerobot_dataset(
    dataset_dir: Path,
    out_dir: Path,
    *,
    tutor_ids: Mapping[str, int | None] | None = None,
    episode_ids: Sequence[str] | None = None,
    robot_type: str | None = None,
    videos: DatasetVideos | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> LeRobotExport:
    """Write the dataset folder ``dataset_dir`` in LeRobot's v3.0 layout into ``out_dir``
    (created; it must not hold an export already).

    tutor_ids: each episode's tutor (by episode id), stored as the episode's ``tutor_id``.
    episode_ids: only these episodes of the dataset, in the dataset's order (None: all).
    robot_type: info.json's ``robot_type``.
    videos: the cameras to render and each episode's recorded file (None: no videos).
    progress: ``progress(done, total)`` while the videos render, in dataset frames.

    Raises ValueError for a dataset LeRobot cannot hold (a rate that is not a whole number
    of frames per second, an episode filter that matches nothing), videos that cannot be
    rendered (`write_dataset_videos`) and what `load_training_frames` raises.
    """
    frames = load_training_frames(dataset_dir)
    fps = _fps(frames)
    columns, features = _frame_columns(frames)
    keep = list(range(frames.episode_count))
    if episode_ids is not None:
        wanted = set(episode_ids)
        keep = [e for e, i in enumerate(frames.episode_ids) if i in wanted]
        if not keep:
            raise ValueError("no episode of the dataset matches the filter")
    rows = np.concatenate(
        [np.arange(frames.episode_rows(e).start, frames.episode_rows(e).stop) for e in keep]
    )
    # Episodes are renumbered 0 .. E' - 1 and frames 0 .. N' - 1 in the export.
    renumber = np.full(frames.episode_count, -1, np.int64)
    renumber[keep] = np.arange(len(keep))
    columns = {k: v[rows] for k, v in columns.items()}
    columns["episode_index"] = renumber[columns["episode_index"]]
    columns["index"] = np.arange(rows.size, dtype=np.int64)

    out_dir.mkdir(parents=True, exist_ok=False)
    (out_dir / "meta").mkdir()
    bytes_per_frame = sum(int(np.asarray(v[:1]).nbytes) for v in columns.values()) or 1
    counts = [frames.episode_rows(e).stop - frames.episode_rows(e).start for e in keep]
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    file_numbers = _file_of_episodes(counts, bytes_per_frame)
    data_files: list[str] = []
    for number in sorted(set(file_numbers)):
        chosen = [e for e, f in enumerate(file_numbers) if f == number]
        lo, hi = int(starts[chosen[0]]), int(starts[chosen[-1] + 1])
        table = pa.table({k: _arrow_column(v[lo:hi]) for k, v in columns.items()})
        relative = DATA_PATH.format(**_location(number))
        (out_dir / relative).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, out_dir / relative)
        data_files.append(relative)

    written = (
        WrittenVideos({}, [{} for _ in keep], [])
        if videos is None
        else write_dataset_videos(out_dir, frames, keep, videos, fps, progress)
    )
    modes = frames.episode_modes
    episode_rows = []
    for new, old in enumerate(keep):
        episode_id = frames.episode_ids[old]
        R = None if frames.R is None or np.isnan(frames.R[old]) else float(frames.R[old])
        location = _location(file_numbers[new])
        episode_rows.append(
            {
                "episode_index": new,
                "tasks": [frames.tasks[0]] if frames.tasks else [],
                "length": int(counts[new]),
                "data/chunk_index": location["chunk_index"],
                "data/file_index": location["file_index"],
                "dataset_from_index": int(starts[new]),
                "dataset_to_index": int(starts[new + 1]),
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                "episode_id": episode_id,
                "mode": modes[old] if modes is not None else "teleop",
                "tutor_id": None if tutor_ids is None else tutor_ids.get(episode_id),
                "R": R,
                **written.episode_columns[new],
            }
        )
    schema = pa.schema(
        [
            ("episode_index", pa.int64()),
            ("tasks", pa.list_(pa.string())),
            ("length", pa.int64()),
            ("data/chunk_index", pa.int64()),
            ("data/file_index", pa.int64()),
            ("dataset_from_index", pa.int64()),
            ("dataset_to_index", pa.int64()),
            ("meta/episodes/chunk_index", pa.int64()),
            ("meta/episodes/file_index", pa.int64()),
            ("episode_id", pa.string()),
            ("mode", pa.string()),
            ("tutor_id", pa.int64()),
            ("R", pa.float64()),
            *(
                (name, pa.float64() if name.endswith("timestamp") else pa.int64())
                for name in written.episode_columns[0]
            ),
        ]
    )
    episodes_path = out_dir / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episode_rows, schema=schema), episodes_path)
    _write_tasks(out_dir / TASKS_PATH, frames.tasks)

    all_features = {**features, **written.features}
    stats = _stats(columns, features)
    (out_dir / STATS_PATH).write_text(json.dumps(stats, indent=1, allow_nan=False) + "\n")
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(keep),
        "total_frames": int(rows.size),
        "total_tasks": len(frames.tasks),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(keep)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if written.features else None,
        "features": all_features,
        "dfactory": {
            "dataset_id": frames.manifest.get("dataset_id"),
            "selection": frames.manifest.get("selection"),
            "subtasks": frames.subtasks,
        },
    }
    (out_dir / INFO_PATH).write_text(json.dumps(info, indent=1, allow_nan=False) + "\n")
    return LeRobotExport(
        out_dir, len(keep), int(rows.size), fps, all_features, data_files, written.files
    )
