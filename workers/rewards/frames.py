"""The frames a reward track is computed at: an episode's recorded frames (inside its trim
window), or the frames a VN dataset selected from it.

Either way the times are episode time in [s], the clock labels use (thumbs, markers), and
``frame_index`` says which frame a value belongs to: the recorded frame's index in its file,
or the dataset's ``frame_index`` (join on ``episode_id`` and ``frame_index`` with the
dataset's ``frames.parquet``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from sim_fleet.episode_reader import read_episode
from workers.datasets.vn_dataset import EpisodeSource


@dataclass(frozen=True)
class Frames:
    """Frame indexes (T,) and their episode times t_s (T,) [s], non-decreasing (a dataset
    may take one recorded frame twice)."""

    frame_index: np.ndarray
    t_s: np.ndarray


def per_frame(
    frames: Frames, at_times: Callable[[np.ndarray], Sequence[np.ndarray]]
) -> list[np.ndarray]:
    """Arrays computed at the distinct frame times, handed to the frames: a time shared by
    several frames has its value split evenly among them, so sums over the frames stay
    what they were over the times.

    Args:
        at_times: (U,) distinct increasing times [s] → arrays (U,).
    """
    unique, inverse, counts = np.unique(frames.t_s, return_inverse=True, return_counts=True)
    return [np.asarray(v)[inverse] / counts[inverse] for v in at_times(unique)]


def recorded_frames(
    storage_dir: Path,
    file_path: str | None,
    trim_start_s: float | None,
    trim_end_s: float | None,
) -> Frames | str:
    """The recorded frames of one episode inside its trim window, or why there are none.

    ``file_path`` is relative to the storage dir; one that leads outside it is refused.
    """
    if file_path is None:
        return "the episode has no file"
    root = storage_dir.resolve()
    path = (root / file_path).resolve()
    if not path.is_relative_to(root):
        return "file path outside the storage"
    try:
        t_s = read_episode(path).t_s
    except (OSError, ValueError) as exc:
        return f"unreadable file: {str(exc)[:200]}"
    window = EpisodeSource("", path, trim_start_s, trim_end_s).window(t_s)
    index = np.arange(t_s.shape[0], dtype=np.int64)[window]
    if index.size == 0:
        return "no frames inside the trim window"
    return Frames(index, t_s[window].astype(np.float64))


def dataset_frames(storage_dir: Path, dataset_path: str) -> dict[str, Frames]:
    """Each episode's selected frames in a VN dataset: its ``frame_index`` and the episode
    time of the recorded frame it took (``source_t_s``).

    Raises:
        OSError: the dataset's frames.parquet cannot be read.
        ValueError: a path outside the storage dir.
    """
    root = storage_dir.resolve()
    path = (root / dataset_path / "frames.parquet").resolve()
    if not path.is_relative_to(root):
        raise ValueError(f"dataset path {dataset_path!r} is outside the storage")
    table = pq.read_table(path, columns=["episode_id", "frame_index", "source_t_s"])
    ids = np.asarray(table["episode_id"].to_numpy(zero_copy_only=False))
    index = table["frame_index"].to_numpy().astype(np.int64)
    times = table["source_t_s"].to_numpy().astype(np.float64)
    out: dict[str, Frames] = {}
    for episode_id in dict.fromkeys(ids.tolist()):
        rows = np.flatnonzero(ids == episode_id)
        order = np.argsort(index[rows], kind="stable")
        out[str(episode_id)] = Frames(index[rows][order], times[rows][order])
    return out
