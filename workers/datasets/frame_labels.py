"""Per-frame labels of a dataset's frames: the subtask in progress and the reward track.

- **subtask_index** of a frame is the number of the episode's subtasks completed at or
  before the frame's source time, from the episode's markers ``{subtask index: t_s}``: the
  labelers' corrected sets, else the tutor's presses, else the simulator's detections
  (``backend.rewards.shaping.choose_markers``, the rule the reward job segments episodes
  by). It never decreases within an episode and lies in [0, n_subtasks]; n_subtasks means
  every subtask is done.
- **reward**, **reward_prog** are a ``rewards`` artifact's r and r_prog (``rewards.parquet``,
  ``workers.rewards.artifact``). An artifact computed at the recorded frames is read at the
  source frames the dataset selected, so they sum to R only over all recorded frames, not
  over the dataset's; an artifact computed for this dataset's own frames is joined on
  ``frame_index`` and keeps that sum. NaN where the artifact has no value for the frame.

Pure numpy and parquet reads; no database.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
from numpy.typing import NDArray

from backend.rewards.shaping import choose_markers
from sim_fleet.episode_reader import EpisodeData

__all__ = [
    "SUBTASK_INDEX_DEFINITION",
    "EpisodeRewards",
    "RewardTracks",
    "file_markers",
    "read_reward_tracks",
    "subtask_indexes",
]

SUBTASK_INDEX_DEFINITION = (
    "subtasks completed at or before the frame's source time (0 .. len(subtasks); "
    "len(subtasks): all done), from the episode's markers: labelers' corrections, else the "
    "tutor's presses, else the simulator's detections"
)
_REWARD_NOTES = {
    "recorded": "reward and reward_prog are the artifact's values at the selected source "
    "frames; they sum to R over the recorded frames, not over the dataset's",
    "dataset": "reward and reward_prog were computed at this dataset's frames; they sum to R",
}


def file_markers(episode: EpisodeData, subtasks: Sequence[str]) -> dict[int, float]:
    """The markers recorded in the episode file: the tutor's presses, else the simulator's
    detections, as ``{subtask index: t_s}`` (the first of each index).

    A detection names its subtask (its index in ``subtasks``; unknown names count by
    order); a press carries its index.
    """
    tutor: dict[int, float] = {}
    detected: dict[int, float] = {}
    for event in episode.subtask_markers:
        data = event.data
        if data.get("source") == "sim":
            name = data.get("name")
            k = subtasks.index(name) if name in subtasks else len(detected)
            detected.setdefault(k, float(event.t_s))
        else:
            tutor.setdefault(int(data.get("index", len(tutor))), float(event.t_s))
    n = len(subtasks)
    return choose_markers(
        [],
        {k: t for k, t in tutor.items() if 0 <= k < n},
        {k: t for k, t in detected.items() if 0 <= k < n},
    )


def subtask_indexes(markers: Mapping[int, float], source_t_s: np.ndarray) -> NDArray[np.int32]:
    """(N,) completed subtasks at each frame: markers with t_s <= the frame's time [s]."""
    times = np.sort(np.fromiter(markers.values(), dtype=np.float64, count=len(markers)))
    return np.searchsorted(times, np.asarray(source_t_s, np.float64), "right").astype(np.int32)


@dataclass(frozen=True)
class EpisodeRewards:
    """One episode's track in an artifact: frame_index (T,) ascending, r_prog and r (T,)."""

    frame_index: NDArray[np.int64]
    r_prog: NDArray[np.float64]
    r: NDArray[np.float64]

    def at(self, frames: np.ndarray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(reward, reward_prog), each (N,), at the frame indexes ``frames``; NaN where the
        track has no value."""
        k = np.asarray(frames, dtype=np.int64)
        if self.frame_index.size == 0:
            return np.full(k.shape, np.nan), np.full(k.shape, np.nan)
        pos = np.searchsorted(self.frame_index, k).clip(max=self.frame_index.size - 1)
        found = self.frame_index[pos] == k
        return np.where(found, self.r[pos], np.nan), np.where(found, self.r_prog[pos], np.nan)


@dataclass(frozen=True)
class RewardTracks:
    """The reward tracks of a dataset's episodes from one ``rewards`` artifact.

    Attributes:
        artifact_id: the artifact's id.
        frames: "recorded" (indexed by recorded frame: read at ``source_frame``) or
            "dataset" (indexed by this dataset's ``frame_index``).
        tracks: the episodes' tracks, by episode id (episodes without one are absent).
        R: each episode's terminal reward R in [0, 10] (None: no R), by episode id.
    """

    artifact_id: str
    frames: str
    tracks: dict[str, EpisodeRewards] = field(default_factory=dict)
    R: dict[str, float | None] = field(default_factory=dict)

    def for_frames(
        self, episode_id: str, frame_index: np.ndarray, source_frame: np.ndarray
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(reward, reward_prog), each (N,), at one episode's output frames (NaN: none)."""
        track = self.tracks.get(episode_id)
        if track is None:
            nan = np.full(np.shape(frame_index), np.nan)
            return nan, nan.copy()
        return track.at(source_frame if self.frames == "recorded" else frame_index)

    def summary(self, episode_rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """The dataset manifest's ``rewards`` entry, given its per-episode rows."""
        return {
            "artifact_id": self.artifact_id,
            "frames": self.frames,
            "episodes_with_track": sum(1 for r in episode_rows if r["episode_id"] in self.tracks),
            "episodes_with_R": sum(1 for r in episode_rows if r.get("R") is not None),
            "note": _REWARD_NOTES[self.frames],
        }


def read_reward_tracks(
    folder: Path, artifact_id: str, frames: str, episode_ids: Collection[str]
) -> RewardTracks:
    """The tracks and R of ``episode_ids`` in the artifact folder ``folder``.

    Raises:
        OSError: rewards.parquet or manifest.json cannot be read.
        ValueError: a manifest that is not JSON.
    """
    wanted = sorted(set(episode_ids))
    table = pq.read_table(
        folder / "rewards.parquet",
        columns=["episode_id", "frame_index", "r_prog", "r"],
        filters=pc.field("episode_id").isin(wanted) if wanted else None,
    )
    ids = np.asarray(table["episode_id"].to_numpy(zero_copy_only=False))
    index = table["frame_index"].to_numpy().astype(np.int64)
    r_prog = table["r_prog"].to_numpy().astype(np.float64)
    r = table["r"].to_numpy().astype(np.float64)
    tracks: dict[str, EpisodeRewards] = {}
    for episode_id in dict.fromkeys(ids.tolist()):
        rows = np.flatnonzero(ids == episode_id)
        order = rows[np.argsort(index[rows], kind="stable")]
        tracks[str(episode_id)] = EpisodeRewards(index[order], r_prog[order], r[order])
    manifest = json.loads((folder / "manifest.json").read_text())
    wanted_set = set(wanted)
    scores = {
        str(e["episode_id"]): (None if e.get("R") is None else float(e["R"]))
        for e in manifest.get("episodes", [])
        if e.get("episode_id") in wanted_set
    }
    return RewardTracks(artifact_id, frames, tracks, scores)
