"""Bot tutors' demonstrations recorded without a fleet, announced as a shard announces them.

A `Pilot` in a sampled operator style (pace, pauses, fumbled grasps, early button presses,
episodes given up) drives one simulated Sonny; ``EpisodeRecorder`` writes the file a shard
would (frames, applied commands, mode, the simulator's subtask detections and the bot's
button presses), and the shard's ``episode_started`` / ``episode_finished`` events go onto
``fleet:events``, where the API's event consumer registers them like any other episode.
The labeling benchmark and tests use it for many varied episodes in seconds of CPU.
"""

from __future__ import annotations

import datetime as dt
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import redis

from bots.pilot import Pilot
from bots.style import OperatorStyle, sample_style
from sim_fleet import bus
from sim_fleet.episode_stats import MotionTrace
from sim_fleet.recording import EpisodeRecorder
from sim_fleet.seeds import TRAINING_SEED_STOP, is_training_seed
from sim_fleet.tasks import TaskProgress, get_task
from sim_fleet.world import World

# Frames are recorded at the fleet's recording rate, one pilot step per frame, in [Hz].
FRAME_HZ = 50.0
ROBOT_ID = "s00-r000"
REGISTER_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Demonstration:
    """One recorded episode, the events that announce it, and the grasps the bot fumbled."""

    episode_id: str
    task: str
    tutor_id: int | None
    started: dict[str, Any]
    finished: dict[str, Any]
    fumbles: int


def record_demonstration(
    world: World,
    storage_dir: Path,
    episode_id: str,
    task: str,
    style: OperatorStyle,
    *,
    seed: int,
    tutor_id: int | None,
    started_at: dt.datetime,
) -> Demonstration:
    """Simulate and record one episode of ``task`` demonstrated in ``style``.

    Args:
        world: a one-robot world (reused between episodes; reset here).
        storage_dir: the storage dir; the file goes under its ``episodes/`` folder.
        episode_id: the new episode's id.
        task: a registered task name.
        style: the bot's operator style.
        seed: the layout seed and the seed of the bot's random choices.
        tutor_id: the user named as the episode's tutor.
        started_at: the episode's wall-clock start.

    Raises:
        ValueError: a seed outside the training range (evaluation holds the rest out).
    """
    if not is_training_seed(seed):
        raise ValueError(
            f"seed {seed} is not a training seed: demonstrations use [0, {TRAINING_SEED_STOP})"
        )
    frame = world.reset(0, task, seed)
    pilot = Pilot(task, style, np.random.default_rng([seed, 0xDE40]), world.object_names)
    progress = TaskProgress(get_task(task), world.object_names)
    trace = MotionTrace()
    metadata = {
        "robot": ROBOT_ID,
        "shard": "0",
        "task": task,
        "seed": str(seed),
        "tutor": "" if tutor_id is None else str(tutor_id),
        "mode": "teleop",
        "session": f"demo-{episode_id[:8]}",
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
    presses: list[dict[str, Any]] = []
    try:
        recorder.write_event(0.0, "mode", {"mode": "teleop", "state": "teleop"})
        ticks = int((pilot.time_limit_s + 1.0) * FRAME_HZ)
        outcome = "failure"
        for tick in range(ticks):
            action = pilot.step(frame)
            world.apply_command(0, action.command)
            world.step()
            frame = world.frame(0)
            recorder.write_frame(frame)
            trace.append(frame.t_s, frame.ee_pos, frame.gripper)
            command = action.command
            payload = {"kind": "target", "pos": command.pos, "quat": command.quat}
            if command.gripper is not None:
                # The gripper command is what a policy learns to send (not the opening).
                payload["gripper"] = command.gripper
            recorder.write_command(frame.t_s, tick, metadata["session"], frame.t_s, payload)
            for name in progress.update(frame):
                recorder.write_event(
                    frame.t_s, "subtask", {"name": name, "source": "sim", "t_s": frame.t_s}
                )
            if action.subtask is not None:
                marker = {
                    "t_s": frame.t_s,
                    "source": "tutor",
                    "name": action.subtask,
                    "index": len(presses),
                }
                presses.append(marker)
                recorder.write_event(frame.t_s, "subtask", marker)
            if action.outcome is not None:
                outcome = action.outcome
                break
        written = recorder.finish(outcome)
    except BaseException:
        recorder.abort()
        raise
    started = {
        "episode_id": episode_id,
        "robot_id": ROBOT_ID,
        "task": task,
        "tutor_id": tutor_id,
        "session": metadata["session"],
        "mode": "teleop",
        "seed": seed,
        "started_at": started_at.timestamp(),
    }
    finished = {
        **started,
        "outcome": outcome,
        "reason": None,
        "success_detected": bool(progress.success),
        "subtasks_detected": [{"name": n, "t_s": t} for n, t in progress.completed],
        "subtask_markers": presses,
        "ended_at": started_at.timestamp() + written.duration_s,
        "file_path": f"episodes/{written.relpath}",
        "bytes": written.bytes,
        "sha256": written.sha256,
        "frame_count": written.frame_count,
        "duration_s": written.duration_s,
        "motion": trace.summary().as_dict(),
    }
    return Demonstration(episode_id, task, tutor_id, started, finished, pilot.fumbles)


def record_demonstrations(
    storage_dir: Path,
    count: int,
    tasks: Sequence[str],
    tutor_ids: Sequence[int | None],
    *,
    seed: int = 0,
    started_before: dt.datetime | None = None,
    style_for: Callable[[int, int], OperatorStyle] | None = None,
) -> list[Demonstration]:
    """``count`` episodes, tasks and tutors taken round robin, each by a bot of its own
    sampled style (``style_for(index, style seed)`` picks another). They start one minute
    apart, the last a minute before ``started_before`` (default: now), so the oldest is
    labeled first.

    Raises:
        ValueError: no tasks or no tutors.
    """
    if not tasks or not tutor_ids:
        raise ValueError("give at least one task and one tutor id (None: no tutor)")
    world = World(1, control_hz=FRAME_HZ)
    end = started_before or dt.datetime.now(dt.UTC)
    demonstrations = []
    for k in range(count):
        style_seed = seed * 100_003 + k
        demonstrations.append(
            record_demonstration(
                world,
                storage_dir,
                uuid.uuid4().hex,
                tasks[k % len(tasks)],
                style_for(k, style_seed) if style_for else sample_style(style_seed),
                seed=style_seed,
                tutor_id=tutor_ids[k % len(tutor_ids)],
                started_at=end - dt.timedelta(minutes=count - k),
            )
        )
    return demonstrations


def announce(client: redis.Redis, demonstrations: Sequence[Demonstration]) -> None:
    """Put each episode's ``episode_started`` and ``episode_finished`` on ``fleet:events``."""
    pipe = client.pipeline(transaction=False)
    for demo in demonstrations:
        for kind, body in (("episode_started", demo.started), ("episode_finished", demo.finished)):
            pipe.xadd(
                bus.EVENTS_STREAM,
                bus.encode_event(kind, **body),  # type: ignore[arg-type]
                maxlen=bus.EVENTS_MAXLEN,
                approximate=True,
            )
    pipe.execute()


def wait_until_registered(
    base_url: str,
    headers: dict[str, str],
    episode_ids: Sequence[str],
    timeout_s: float = REGISTER_TIMEOUT_S,
) -> None:
    """Poll ``GET /api/episodes`` until it lists every episode as ended.

    Raises:
        TimeoutError: some were not registered in time (their count in the message).
    """
    wanted = set(episode_ids)
    deadline = time.monotonic() + timeout_s
    with httpx.Client(base_url=base_url, headers=headers, timeout=30.0) as http:
        while True:
            seen: set[str] = set()
            offset = 0
            while True:
                res = http.get("/api/episodes", params={"limit": 500, "offset": offset})
                res.raise_for_status()
                page = res.json()
                seen |= {e["id"] for e in page["items"] if e["ended_at"] is not None}
                offset += len(page["items"])
                if not page["items"] or offset >= page["total"]:
                    break
            missing = wanted - seen
            if not missing:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"{len(missing)} of {len(wanted)} episodes not registered")
            time.sleep(0.2)
