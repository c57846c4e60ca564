"""Records an episode of the scripted expert into an MCAP file, with no fleet.

One simulated Sonny runs a task's scripted expert at the fleet's recording rate (50 Hz) and
``EpisodeRecorder`` writes what a shard would: frames, the applied commands, the mode and
the subtask markers the simulator detects, a tutor's marker presses (the detected times
plus a reaction delay), and optionally head-camera JPEGs. Once the expert is done the
robot holds still until ``duration_s``. Used by the replay benchmark and its tests, which
need files exactly like the fleet's without starting one.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from sqlalchemy.orm import Session

from backend.episodes.ingest import apply_event
from sim_fleet.cameras import encode_jpeg
from sim_fleet.recording import EpisodeRecorder, RecordedFile
from sim_fleet.tasks import TaskProgress, get_task
from sim_fleet.tasks.expert import ScriptedExpert
from sim_fleet.world import World

# Recording rate of the fleet's frames in [Hz].
FRAME_HZ = 50.0
# How long after the simulator's detection the scripted tutor presses "subtask done" in [s].
TUTOR_REACTION_S = 0.35
_OFF_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
)


@dataclass(frozen=True)
class ScriptedEpisode:
    """What `record_scripted_episode` wrote.

    Attributes:
        file: the finished file (path, sha256, frame count, ...).
        relpath: its path relative to the storage dir (what the episode row stores).
        task: the task's name.
        tutor_id: the tutor named in the file's metadata.
        started_at: its wall-clock start.
        detected: (name, t_s) subtasks the simulator detected, in order.
        tutor_markers: (name, t_s) the scripted tutor's marker presses, in order.
        outcome: "success" when the task was done in time, else "failure".
        seed: the task's layout seed.
    """

    file: RecordedFile
    relpath: str
    task: str
    tutor_id: int | None
    started_at: dt.datetime
    detected: list[tuple[str, float]]
    tutor_markers: list[tuple[str, float]]
    outcome: str
    seed: int = 0


def record_scripted_episode(
    storage_dir: Path,
    episode_id: str,
    *,
    task: str = "pack_items",
    duration_s: float = 60.0,
    seed: int = 0,
    speed: float = 0.7,
    tutor_id: int | None = None,
    camera_hz: float = 0.0,
    camera_px: int = 96,
    intervention_s: tuple[float, float] | None = None,
    started_at: dt.datetime | None = None,
) -> ScriptedEpisode:
    """Simulate and record one episode of ``task`` lasting ``duration_s`` [s].

    Args:
        storage_dir: the storage dir; the file goes under its ``episodes/`` folder.
        episode_id: the file's episode id.
        task: a registered task name.
        duration_s: episode length in [s] (frames at 50 Hz).
        seed: layout seed of the task.
        speed: the expert's speed factor in [0.5, 2].
        tutor_id: written as the file's ``tutor`` metadata.
        camera_hz: head-camera frames per second (0: no camera channel).
        camera_px: side of the square camera image in [px].
        intervention_s: (start, end) times in [s] of a supervisor intervention, if any.
        started_at: wall-clock start (default: now).

    Raises:
        ValueError: for a speed outside [0.5, 2] or a non-positive duration.
    """
    if duration_s <= 0:
        raise ValueError(f"duration_s must be positive, got {duration_s}")
    world = World(1, control_hz=FRAME_HZ)
    expert = ScriptedExpert(task, world.object_names, speed=speed)
    progress = TaskProgress(get_task(task), world.object_names)
    started_at = started_at or dt.datetime.now(dt.UTC)
    metadata = {
        "robot": "s00-r000",
        "shard": "0",
        "task": task,
        "seed": str(seed),
        "tutor": "" if tutor_id is None else str(tutor_id),
        "mode": "teleop",
        "session": "scripted",
        "model_version": "",
        "code_version": "",
    }
    recorder = EpisodeRecorder.open(
        storage_dir / "episodes",
        episode_id,
        metadata,
        world.joint_names,
        world.object_names,
        started_at,
    )
    renderer = mujoco.Renderer(world.model, camera_px, camera_px) if camera_hz > 0 else None
    try:
        frame = world.reset(0, task, seed)
        recorder.write_event(0.0, "mode", {"mode": "teleop", "state": "teleop"})
        next_camera_s = 0.0
        pending_tutor: list[tuple[float, str]] = []
        tutor_markers: list[tuple[str, float]] = []
        intervening = False
        for tick in range(round(duration_s * FRAME_HZ)):
            command = expert.next_command(frame)
            world.apply_command(0, command)
            world.step()
            frame = world.frame(0)
            recorder.write_frame(frame)
            recorder.write_command(
                frame.t_s,
                tick,
                "scripted",
                frame.t_s,
                {
                    "kind": "target",
                    "pos": command.pos,
                    "quat": command.quat,
                    "gripper": command.gripper,
                },
            )
            for name in progress.update(frame):
                recorder.write_event(
                    frame.t_s, "subtask", {"name": name, "source": "sim", "t_s": frame.t_s}
                )
                pending_tutor.append((frame.t_s + TUTOR_REACTION_S, name))
            while pending_tutor and pending_tutor[0][0] <= frame.t_s:
                _, name = pending_tutor.pop(0)
                marker = {"t_s": frame.t_s, "source": "tutor", "name": name}
                recorder.write_event(frame.t_s, "subtask", {**marker, "index": len(tutor_markers)})
                tutor_markers.append((name, frame.t_s))
            if intervention_s is not None:
                inside = intervention_s[0] <= frame.t_s < intervention_s[1]
                if inside != intervening:
                    intervening = inside
                    phase = "start" if inside else "end"
                    recorder.write_event(frame.t_s, "intervention", {"phase": phase})
            if renderer is not None and frame.t_s >= next_camera_s:
                recorder.write_image(frame.t_s, "head_cam", _render(renderer, world), "jpeg")
                next_camera_s += 1.0 / camera_hz
        outcome = "success" if progress.success else "failure"
        written = recorder.finish(outcome)
    except BaseException:
        recorder.abort()
        raise
    finally:
        if renderer is not None:
            renderer.close()
    relpath = f"episodes/{written.relpath}"
    return ScriptedEpisode(
        written,
        relpath,
        task,
        tutor_id,
        started_at,
        list(progress.completed),
        tutor_markers,
        outcome,
        seed,
    )


def register_episode(db: Session, storage_dir: Path, episode: ScriptedEpisode) -> str:
    """Registers a recorded episode in the database as the fleet's events do (started, then
    finished with its file); returns its id. The caller commits."""
    body: dict[str, object] = {
        "episode_id": episode.file.episode_id,
        "robot_id": "s00-r000",
        "task": episode.task,
        "seed": episode.seed,
        "tutor_id": episode.tutor_id,
        "mode": "teleop",
        "started_at": episode.started_at.timestamp(),
    }
    apply_event(db, storage_dir, "episode_started", body)
    finished = {
        **body,
        "outcome": episode.outcome,
        "success_detected": episode.outcome == "success",
        "subtasks_detected": [{"name": n, "t_s": t} for n, t in episode.detected],
        "subtask_markers": [
            {"name": n, "t_s": t, "index": k} for k, (n, t) in enumerate(episode.tutor_markers)
        ],
        "ended_at": episode.started_at.timestamp() + episode.file.duration_s,
        "file_path": episode.relpath,
        "bytes": episode.file.bytes,
        "sha256": episode.file.sha256,
        "frame_count": episode.file.frame_count,
        "duration_s": episode.file.duration_s,
    }
    apply_event(db, storage_dir, "episode_finished", finished)
    return episode.file.episode_id


def _render(renderer: mujoco.Renderer, world: World) -> bytes:
    """One head-camera JPEG, rendered as the fleet's cameras are (no shadows, reflections
    or skybox)."""
    renderer.update_scene(world.data(0), camera="head_cam")
    for flag in _OFF_FLAGS:
        renderer.scene.flags[flag] = False
    rgb: np.ndarray = renderer.render()
    return encode_jpeg(rgb)
