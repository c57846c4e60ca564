"""A dataset folder as the arrays a trainer reads: `load_training_frames`.

The trainer reads datasets only through this module, so the parquet layout can change
without it noticing. Rows are in the dataset's order: episode by episode (``episode_index``
0 .. E - 1), each episode's frames in time order at the dataset's rate.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
from numpy.typing import NDArray

from workers.datasets.parquet_io import DATASET_FORMAT, READABLE_FORMATS
from workers.datasets.stats import STATS_FILE, column_block

__all__ = ["DATASET_FORMAT", "TrainingFrames", "load_training_frames"]

# Index columns and flags that are returned as their own fields, not in `columns`.
_INDEX_COLUMNS = ("episode_id", "episode_index", "frame_index", "source_frame", "intervention")


@dataclass(frozen=True, eq=False)
class TrainingFrames:
    """Every frame of one dataset, as numpy arrays. N frames, E episodes, m objects, n
    joints; world frame, metres, radians, seconds; arm 0 left, 1 right, arm-major when
    flattened; quaternions (w, x, y, z).

    Attributes:
        columns: every per-frame value by its frames.parquet name, each (N, d) float32 (a
            scalar column has d = 1):

            - ``t_s`` (1): output time since the episode's first frame [s], j * frame_period_s;
              ``source_t_s`` (1): episode time of the recorded frame it took [s].
            - ``observation.qpos`` (n): joint positions [rad or m], in manifest
              ``joint_names`` order.
            - ``observation.ee_pos`` (6) [m], ``observation.ee_quat`` (8), both hands.
            - ``observation.gripper`` (2): opening in [0, 1], 1 = open.
            - ``observation.object_pos`` (3m) [m], ``observation.object_quat`` (4m): the
              objects in ``object_names`` order, object-major (object 0's x, y, z first).
            - ``action.target_pos`` (6) [m], ``action.target_quat`` (8): the commanded
              target pose at the frame; ``action.gripper`` (2): the gripper opening
              command in force at the frame (for episodes whose commands carry none, the
              opening at the next frame; the last frame of an episode holds still).
            - ``action.delta_pos`` (6) [m], ``action.delta_rotvec`` (6) [rad, in the hand's
              frame], ``action.delta_gripper`` (2): the commanded change up to the next
              frame.
            - ``task_index`` (1): index into ``tasks``.
            - ``subtask_index`` (1): subtasks completed at or before the frame, 0 ..
              len(manifest["subtasks"]) (that value: all done); never decreases within an
              episode.
            - ``reward``, ``reward_prog`` (1), only when the dataset was built with a reward
              artifact (manifest ``rewards``): the per-frame reward r_t and the progress
              reward r_prog; NaN on frames of episodes without a track.
        episode_index: (N,) int64, the episode of each frame (0 .. E - 1).
        frame_index: (N,) int64, the frame's index within its episode (0 .. len - 1).
        source_frame: (N,) int64, the recorded frame it took (counting from the file's start).
        episode_ids: (E,) the episodes' ids, by episode index.
        episode_starts: (E + 1,) int64 row offsets: episode e is rows
            ``episode_starts[e]:episode_starts[e + 1]``; ``episode_starts[-1] == N``.
        frame_period_s: time between consecutive frames of an episode [s] (1 / rate_hz).
        stats: stats.json's ``columns``: per column name, ``mean``, ``std``, ``min``,
            ``max``, ``q01``, ``q99`` (lists of d floats, None where a dimension has no finite
            value) and ``count`` (d ints), over all N frames (``workers.datasets.stats``).
        manifest: the dataset's manifest.json.
        tasks: task names ``task_index`` refers to.
        object_names: (m,) object names, the order of the object columns.
        subtasks: the subtask names ``subtask_index`` counts, in order.
        R: (E,) float64 terminal reward per episode in [0, 10], NaN for an episode without
            one; None when the dataset has no reward artifact.
        intervention: (N,) bool, True on the frames a supervisor drove (corrections); None:
            no such frame (a /2 dataset, or frames built in memory).
        episode_modes: (E,) each episode's mode (teleop, policy, supervised); None: every
            episode is a demonstration (teleop).
    """

    columns: dict[str, NDArray[np.float32]]
    episode_index: NDArray[np.int64]
    frame_index: NDArray[np.int64]
    source_frame: NDArray[np.int64]
    episode_ids: list[str]
    episode_starts: NDArray[np.int64]
    frame_period_s: float
    stats: dict[str, Any]
    manifest: dict[str, Any]
    tasks: list[str]
    object_names: list[str]
    subtasks: list[str]
    R: NDArray[np.float64] | None
    intervention: NDArray[np.bool_] | None = None
    episode_modes: list[str] | None = None

    @property
    def frame_count(self) -> int:
        """N, the number of frames."""
        return int(self.episode_index.shape[0])

    @property
    def episode_count(self) -> int:
        """E, the number of episodes."""
        return len(self.episode_ids)

    def episode_rows(self, episode: int) -> slice:
        """The rows of one episode (by episode index)."""
        return slice(int(self.episode_starts[episode]), int(self.episode_starts[episode + 1]))


def load_training_frames(dataset_dir: Path | str) -> TrainingFrames:
    """Read the dataset folder ``dataset_dir`` (frames.parquet, episodes.parquet,
    manifest.json, stats.json) into a `TrainingFrames`.

    Raises:
        OSError: a file of the dataset is missing or unreadable.
        ValueError: a dataset of another format (rebuild it with the current job) or with
            inconsistent files.

    A /2 dataset (`READABLE_FORMATS`) reads with no intervention frames and every episode
    a demonstration.
    """
    folder = Path(dataset_dir)
    manifest: dict[str, Any] = json.loads((folder / "manifest.json").read_text())
    if manifest.get("format") not in READABLE_FORMATS:
        raise ValueError(
            f"dataset {folder} has format {manifest.get('format')!r}; expected one of "
            f"{list(READABLE_FORMATS)} (rebuild it to get the training columns)"
        )
    stats = json.loads((folder / STATS_FILE).read_text())
    table = pq.read_table(folder / "frames.parquet")
    columns = {
        name: np.ascontiguousarray(column_block(table.column(name)), dtype=np.float32)
        for name in table.column_names
        if name not in _INDEX_COLUMNS
    }
    episode_index = table["episode_index"].to_numpy().astype(np.int64)
    episodes = pq.read_table(folder / "episodes.parquet").to_pylist()
    episode_ids = [str(e["episode_id"]) for e in episodes]
    counts = np.array([int(e["frames"]) for e in episodes], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    expected = np.repeat(np.arange(len(episodes), dtype=np.int64), counts)
    if not np.array_equal(expected, episode_index):
        raise ValueError(f"dataset {folder}: frames.parquet rows do not follow episodes.parquet")
    intervention = None
    if "intervention" in table.column_names:
        flags = np.asarray(table["intervention"].to_numpy(zero_copy_only=False), dtype=bool)
        intervention = flags if flags.any() else None
    modes = [str(e["mode"]) for e in episodes] if episodes and "mode" in episodes[0] else None
    R = None
    if manifest.get("rewards") is not None:
        R = np.array(
            [np.nan if e.get("R") is None else float(e["R"]) for e in episodes], np.float64
        )
    return TrainingFrames(
        columns=columns,
        episode_index=episode_index,
        frame_index=table["frame_index"].to_numpy().astype(np.int64),
        source_frame=table["source_frame"].to_numpy().astype(np.int64),
        episode_ids=episode_ids,
        episode_starts=starts,
        frame_period_s=float(manifest["frame_period_s"]),
        stats=dict(stats["columns"]),
        manifest=manifest,
        tasks=list(manifest["tasks"]),
        object_names=list(manifest["object_names"]),
        subtasks=list(manifest.get("subtasks", [])),
        R=R,
        intervention=intervention,
        episode_modes=modes,
    )
