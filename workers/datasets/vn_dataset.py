"""Building a velocity-normalized training dataset from episode files (no database).

``build_vn_dataset`` reads every episode (pass 1: the motion VN needs), measures the task's
speed statistics, then selects frames per episode and writes its training rows (pass 2).
Frames are selected by VN (``selection="vn"``) or, for the raw-rate baseline, by plain
downsampling to the same rate (``"uniform"``, `uniform_frames`). The arrays of the episodes
that fit in `CACHE_BYTES` are kept from pass 1; the rest are read again. The folder it
writes holds:

    frames.parquet    one row per output frame: episode, output index and time, the source
                      frame it took and that frame's time, task_index, subtask_index,
                      intervention (True while a supervisor drove, `corrections`), reward
                      and reward_prog (with a reward artifact, `frame_labels`),
                      observations (with the task's object poses) and actions
                      (`training_arrays`)
    episodes.parquet  one row per episode (also in the manifest): its mode (teleop, policy
                      or supervised), intervention_frames (output frames with the flag)
                      and interventions (runs of them), R when rewarded
    stats.json        per-column normalization statistics over all frames (`stats`)
    manifest.json     parameters, task statistics, speed variance, per-episode rows, the
                      object, task and subtask names the columns refer to, version
    report.png        per-episode perceived-speed distributions before and after (`report`)

Only frames inside an episode's trim window are used; ``source_frame`` still counts from
the start of the recorded file. Gripper observations are stored as recorded (opening,
1 = open); VN reads closure = 1 - opening.

Format ``dfactory.vn_dataset/3`` (manifest ``format``) added the ``intervention`` column and
the episodes' ``mode`` and intervention counts; ``action.gripper`` is the gripper command in
force at the frame (in /2 datasets built before the command was recorded it was the opening
at the next frame). Readers still take /2 datasets, every frame then intervention=False and
every episode teleop.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from backend import __version__
from sim_fleet.episode_reader import EpisodeData, read_episode
from sim_fleet.tasks import UnknownTaskError, get_task
from workers.datasets.corrections import episode_mode, intervention_segments
from workers.datasets.frame_labels import (
    SUBTASK_INDEX_DEFINITION,
    RewardTracks,
    file_markers,
    subtask_indexes,
)
from workers.datasets.parquet_io import DATASET_FORMAT, FramesWriter, write_rows
from workers.datasets.report import speed_report_png
from workers.datasets.stats import STATS_FILE, write_stats
from workers.datasets.training_arrays import POSE_COLUMNS, EpisodeArrays, training_arrays
from workers.runtime import JobInputError
from workers.vn import (
    EpisodeMotion,
    TaskSpeedStats,
    VNInputError,
    VNParams,
    perceived_speed,
    perceived_speed_variance,
    select_frames,
    task_statistics,
    uniform_frames,
)

FORMAT = DATASET_FORMAT
SELECTIONS = ("vn", "uniform")
CACHE_BYTES = 256 * 2**20
# Share of the progress bar each pass takes; the rest is the variance and the report.
READ_SHARE, WRITE_SHARE = 0.4, 0.5
VARIANCE_DEFINITION = (
    "per episode, the median perceived speed (6-D end-effector displacement between "
    "consecutive output frames times rate_hz, over moving steps); variance (ddof 0) of those "
    "medians across episodes, and of their natural logs; baseline = uniform downsampling to "
    "the same rate"
)
Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class EpisodeSource:
    """An episode to read: its id, the absolute path of its MCAP file and its trim window.

    start_s, end_s: only frames with start_s <= t_s <= end_s [s] are used (None: no bound).
    mode: the registry's mode (teleop, policy, supervised); None: the file's
    (`corrections.episode_mode`).
    """

    episode_id: str
    path: Path
    start_s: float | None = None
    end_s: float | None = None
    mode: str | None = None

    def window(self, t_s: np.ndarray) -> slice:
        """The frames of the trim window, as a slice of the recorded frames."""
        lo = 0 if self.start_s is None else int(np.searchsorted(t_s, self.start_s, "left"))
        hi = t_s.size if self.end_s is None else int(np.searchsorted(t_s, self.end_s, "right"))
        return slice(lo, max(lo, hi))


@dataclass(frozen=True)
class DatasetBuild:
    """What `build_vn_dataset` wrote: counts, the manifest and the job result summary."""

    episode_count: int
    frame_count: int
    episode_seconds: float
    manifest: dict[str, Any]
    result: dict[str, Any]


@dataclass
class _Inputs:
    """Pass 1's findings: the usable episodes, their motion and first frame, the skipped."""

    kept: list[EpisodeSource] = field(default_factory=list)
    motions: list[EpisodeMotion] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)
    cache: dict[str, EpisodeArrays] = field(default_factory=dict)
    skipped: list[dict[str, str]] = field(default_factory=list)
    joint_names: tuple[str, ...] = ()
    object_names: tuple[str, ...] = ()
    # Per kept episode: its rows of the objects (in object_names order) and its markers.
    object_rows: list[list[int]] = field(default_factory=list)
    markers: list[dict[int, float]] = field(default_factory=list)
    # Per kept episode: its mode and its window's intervention flags (None: no such frame).
    modes: list[str] = field(default_factory=list)
    interventions: list[np.ndarray | None] = field(default_factory=list)


def episode_motion(episode: EpisodeData, window: slice = slice(None)) -> EpisodeMotion:
    """The arrays VN reads, of the frames in `window`.

    Raises VNInputError for fewer than two frames or bad values.
    """
    closure = np.clip(1.0 - episode.gripper[window].astype(np.float64), 0.0, 1.0)
    return EpisodeMotion(t_s=episode.t_s[window], ee_pos=episode.ee_pos[window], gripper=closure)


def dataset_object_names(task: str, recorded: Sequence[str]) -> tuple[str, ...]:
    """The objects a dataset observes: the registered task's objects when the file has them
    all, else every recorded object, in the file's order."""
    try:
        wanted = get_task(task).objects
    except UnknownTaskError:
        return tuple(recorded)
    return tuple(wanted) if set(wanted) <= set(recorded) else tuple(recorded)


def _object_rows(episode: EpisodeData, names: Sequence[str]) -> list[int]:
    missing = [n for n in names if n not in episode.object_names]
    if missing:
        raise ValueError(f"objects {missing} are not recorded (it has {episode.object_names})")
    return [episode.object_names.index(n) for n in names]


def _read_all(
    sources: Sequence[EpisodeSource],
    skipped: Sequence[dict[str, str]],
    report: Progress,
    task: str,
    subtasks: Sequence[str],
    markers: Mapping[str, Mapping[int, float]] | None,
) -> _Inputs:
    found = _Inputs(skipped=list(skipped))
    cached_bytes = 0
    for k, source in enumerate(sources):
        try:
            episode = read_episode(source.path)
            window = source.window(episode.t_s)
            motion = episode_motion(episode, window)
            if found.kept and episode.joint_names != found.joint_names:
                raise ValueError(f"joints {list(episode.joint_names)} differ from the first")
            names = found.object_names if found.kept else None
            names = names or dataset_object_names(task, episode.object_names)
            rows = _object_rows(episode, names)
            flags = episode.intervention[window]
        except (OSError, ValueError) as exc:
            found.skipped.append({"episode_id": source.episode_id, "reason": str(exc)[:300]})
        else:
            found.joint_names = episode.joint_names
            found.object_names = names
            found.kept.append(source)
            found.motions.append(motion)
            found.offsets.append(int(window.start))
            found.object_rows.append(rows)
            found.modes.append(episode_mode(episode.metadata.get("mode"), source.mode, flags))
            found.interventions.append(flags.copy() if flags.any() else None)
            found.markers.append(
                file_markers(episode, subtasks)
                if markers is None
                else dict(markers.get(source.episode_id, {}))
            )
            size = motion.t_s.size * (len(episode.joint_names) + 30 + 7 * len(rows)) * 4
            if cached_bytes + size <= CACHE_BYTES:
                found.cache[source.episode_id] = EpisodeArrays.of(episode, window, rows)
                cached_bytes += size
        report(READ_SHARE * (k + 1) / len(sources), f"read {k + 1} of {len(sources)} episodes")
    if not found.kept:
        reasons = "; ".join(f"{s['episode_id']}: {s['reason']}" for s in found.skipped[:3])
        raise JobInputError(f"none of the {len(sources)} episodes could be used ({reasons})")
    return found


def _moving_speed(ee_pos: np.ndarray, indices: np.ndarray, params: VNParams) -> np.ndarray:
    speed = perceived_speed(ee_pos, indices, params.rate_hz)
    return speed[speed >= params.moving_speed_m_s]


def _median(speed: np.ndarray) -> float | None:
    return float(np.median(speed)) if speed.size else None


def _widths(found: _Inputs) -> dict[str, int]:
    m = len(found.object_names)
    return {
        "observation.qpos": len(found.joint_names),
        "observation.object_pos": 3 * m,
        "observation.object_quat": 4 * m,
        **POSE_COLUMNS,
    }


def _scalars(rewards: RewardTracks | None) -> dict[str, pa.DataType]:
    scalars = {"task_index": pa.int32(), "subtask_index": pa.int32(), "intervention": pa.bool_()}
    if rewards is not None:
        scalars.update(reward=pa.float64(), reward_prog=pa.float64())
    return scalars


def _write_frames(
    out_dir: Path,
    found: _Inputs,
    stats: TaskSpeedStats,
    params: VNParams,
    report: Progress,
    selection_kind: str,
    rewards: RewardTracks | None,
) -> tuple[list[dict[str, Any]], list[np.ndarray], list[np.ndarray], int]:
    """Pass 2: select, materialize and write; returns rows, speeds before/after, frame count."""
    rows: list[dict[str, Any]] = []
    before_all: list[np.ndarray] = []
    after_all: list[np.ndarray] = []
    n = len(found.kept)
    with FramesWriter(out_dir / "frames.parquet", _widths(found), _scalars(rewards)) as writer:
        for i, (source, motion) in enumerate(zip(found.kept, found.motions, strict=True)):
            arrays = found.cache.pop(source.episode_id, None)
            if arrays is None:
                episode = read_episode(source.path)
                window = source.window(episode.t_s)
                arrays = EpisodeArrays.of(episode, window, found.object_rows[i])
            uniform = uniform_frames(motion.t_s, params.rate_hz)
            if selection_kind == "uniform":
                selection = uniform
            else:
                selection = select_frames(motion.t_s, motion.ee_pos, motion.gripper, stats, params)
            k = selection.indices
            source_frames = k + found.offsets[i]
            flags = found.interventions[i]
            intervention = np.zeros(k.size, dtype=bool) if flags is None else flags[k]
            columns: dict[str, np.ndarray] = {
                **training_arrays(arrays, k),
                "task_index": np.zeros(k.size, dtype=np.int32),
                "subtask_index": subtask_indexes(found.markers[i], motion.t_s[k]),
                "intervention": intervention,
            }
            row_extra: dict[str, Any] = {}
            if rewards is not None:
                columns["reward"], columns["reward_prog"] = rewards.for_frames(
                    source.episode_id, np.arange(k.size), source_frames
                )
                row_extra["R"] = rewards.R.get(source.episode_id)
            first_row = writer.rows
            writer.write_episode(
                source.episode_id, i, selection.out_t_s, source_frames, motion.t_s[k], columns
            )
            before = _moving_speed(motion.ee_pos, uniform.indices, params)
            after = _moving_speed(motion.ee_pos, k, params)
            before_all.append(before)
            after_all.append(after)
            rows.append(
                {
                    "episode_id": source.episode_id,
                    "episode_index": i,
                    "first_row": first_row,
                    "frames": int(k.size),
                    "first_source_frame": found.offsets[i],
                    "source_frames": int(motion.t_s.size),
                    "duration_s": motion.duration_s,
                    "output_duration_s": float(selection.out_t_s[-1]),
                    "baseline_frames": int(uniform.indices.size),
                    "speedup": selection.speedup,
                    "baseline_median_speed_m_s": _median(before),
                    "vn_median_speed_m_s": _median(after),
                    "subtasks_completed": len(found.markers[i]),
                    "mode": found.modes[i],
                    "intervention_frames": int(np.count_nonzero(intervention)),
                    "interventions": intervention_segments(intervention),
                    **row_extra,
                }
            )
            report(READ_SHARE + WRITE_SHARE * (i + 1) / n, f"normalized {i + 1} of {n} episodes")
        frame_count = writer.rows
    write_rows(out_dir / "episodes.parquet", rows)
    return rows, before_all, after_all, frame_count


def build_vn_dataset(
    sources: Sequence[EpisodeSource],
    params: VNParams,
    out_dir: Path,
    *,
    name: str,
    task: str,
    dataset_id: str,
    job_id: str | None = None,
    progress: Progress | None = None,
    skipped: Sequence[dict[str, str]] = (),
    selection: str = "vn",
    subtasks: Sequence[str] = (),
    markers: Mapping[str, Mapping[int, float]] | None = None,
    rewards: RewardTracks | None = None,
) -> DatasetBuild:
    """Write the dataset of ``sources`` into the empty folder ``out_dir``.

    Args:
        selection: "vn" (velocity-normalized frame selection) or "uniform" (every frame
            nearest a multiple of 1 / rate_hz: the raw-rate baseline at the same rate).
        subtasks: the task's subtask names, in order (what subtask_index counts).
        markers: each episode's chosen markers ``{subtask index: t_s}`` (labelers' >
            tutor's > detected, by the caller); None: read from each file (tutor's presses,
            else the detections). An episode missing from the mapping has none.
        rewards: the reward artifact's tracks of these episodes (`read_reward_tracks`);
            None: no reward columns and no R.

    Unreadable episodes, and those with fewer than two frames in their trim window,
    another joint layout than the first or without the first's objects, are skipped and
    listed in the manifest after ``skipped`` (episodes the caller left out, with the
    reason). ``progress(fraction, message)`` is called after every episode. Raises
    JobInputError when no episode can be used, ValueError for an unknown ``selection`` and
    VNInputError (from `task_statistics`) when none of the episodes moves.
    """
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {list(SELECTIONS)}, got {selection!r}")
    report = progress or (lambda _fraction, _message: None)
    found = _read_all(sources, skipped, report, task, subtasks, markers)
    stats = task_statistics(found.motions, params)
    rows, before, after, frame_count = _write_frames(
        out_dir, found, stats, params, report, selection, rewards
    )
    write_stats(out_dir)

    report(READ_SHARE + WRITE_SHARE, "measuring the speed variance")
    try:
        variance: dict[str, Any] | None = perceived_speed_variance(
            found.motions, stats, params
        ).to_dict()
        variance_note = None
    except VNInputError as exc:
        variance, variance_note = None, str(exc)
    report(READ_SHARE + WRITE_SHARE + 0.05, "drawing the report")
    shown = speed_report_png(
        out_dir / "report.png",
        before,
        after,
        title=f"{name}: perceived speed per episode ({len(rows)} episodes)",
        lower_breakpoint_m_s=stats.lower_breakpoint_m_s,
        rate_hz=params.rate_hz,
        summary=_variance_line(variance) if variance else (variance_note or ""),
    )
    episode_seconds = float(sum(m.duration_s for m in found.motions))
    manifest: dict[str, Any] = {
        "format": FORMAT,
        "dataset_id": dataset_id,
        "name": name,
        "task": task,
        "job_id": job_id,
        "created_at": dt.datetime.now(dt.UTC).isoformat(),
        "code_version": {
            "dfactory": __version__,
            "numpy": np.__version__,
            "pyarrow": pa.__version__,
        },
        "params": params.to_dict(),
        "selection": selection,
        "task_statistics": stats.to_dict(),
        "variance": variance,
        "variance_note": variance_note,
        "variance_definition": VARIANCE_DEFINITION,
        "episode_count": len(rows),
        "frame_count": frame_count,
        "source_frame_count": int(sum(m.t_s.size for m in found.motions)),
        "episode_modes": _mode_counts(rows),
        "intervention_frame_count": int(sum(r["intervention_frames"] for r in rows)),
        "episode_seconds": episode_seconds,
        "joint_names": list(found.joint_names),
        "object_names": list(found.object_names),
        "tasks": [task],
        "subtasks": list(subtasks),
        "subtask_index_definition": SUBTASK_INDEX_DEFINITION,
        "columns": _widths(found),
        "scalar_columns": {k: str(v) for k, v in _scalars(rewards).items()},
        "frame_period_s": 1.0 / params.rate_hz,
        "rewards": None if rewards is None else rewards.summary(rows),
        "files": {
            "frames": "frames.parquet",
            "episodes": "episodes.parquet",
            "stats": STATS_FILE,
            "report": "report.png",
        },
        "report_episodes": shown,
        "episodes": rows,
        "skipped": found.skipped,
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1, allow_nan=False))
    report(1.0, f"wrote {frame_count} frames of {len(rows)} episodes")
    return DatasetBuild(
        episode_count=len(rows),
        frame_count=frame_count,
        episode_seconds=episode_seconds,
        manifest=manifest,
        result={
            "dataset_id": dataset_id,
            "selection": selection,
            "episode_count": len(rows),
            "frame_count": frame_count,
            "skipped": len(found.skipped),
            "episode_modes": manifest["episode_modes"],
            "intervention_frame_count": manifest["intervention_frame_count"],
            "reward_artifact_id": None if rewards is None else rewards.artifact_id,
            "variance": _variance_summary(variance),
            "task_statistics": stats.to_dict(),
        },
    )


def _mode_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["mode"]] = counts.get(row["mode"], 0) + 1
    return counts


def _variance_summary(variance: dict[str, Any] | None) -> dict[str, Any] | None:
    if variance is None:
        return None
    return {k: v for k, v in variance.items() if not k.endswith("medians_m_s")}


def _variance_line(variance: dict[str, Any]) -> str:
    return (
        f"speed variance {variance['baseline_variance']:.2e} -> {variance['vn_variance']:.2e} "
        f"m²/s² ({100 * variance['variance_reduction']:.0f}% cut)\nlog-variance "
        f"{variance['baseline_log_variance']:.3f} -> {variance['vn_log_variance']:.3f} "
        f"({100 * variance['log_variance_reduction']:.0f}% cut)"
    )
