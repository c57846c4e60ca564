"""State messages as the shard writes them: the bytes the plain JSON encoder gives."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import orjson

from sim_fleet import bus
from sim_fleet.frames import FrameBatch
from sim_fleet.resp import publish
from sim_fleet.shard.states import FLOAT_ARRAYS, StateEncoder

N_OBJECTS = 6


@dataclass
class Progress:
    done: np.ndarray
    success: bool = False


@dataclass
class Robot:
    robot_id: str
    state: str = "teleop"
    task: str | None = "pick_place"
    episode_id: str | None = "ep-1"
    last_seq: int = 7
    last_client_t: float = 1.7e12 + 0.125
    progress: Progress | None = None
    rejected: int = 0
    last_error: str | None = None
    channel: bytes = field(init=False)

    def __post_init__(self) -> None:
        self.channel = bus.state_channel(self.robot_id).encode()


def _batch(rng: np.random.Generator, n: int, n_objects: int = N_OBJECTS) -> FrameBatch:
    def floats(*shape: int) -> np.ndarray:
        values = rng.standard_normal(shape) * 10.0 ** rng.integers(-20, 6, shape)
        values.flat[::7] = 0.0
        values.flat[1::11] = -0.0
        return values

    return FrameBatch(
        t_s=rng.random(n) * 100.0,
        qpos=floats(n, 16),
        qvel=floats(n, 16),
        ee_pos=floats(n, 2, 3),
        ee_quat=floats(n, 2, 4),
        gripper=rng.random((n, 2)),
        target_pos=floats(n, 2, 3),
        target_quat=floats(n, 2, 4),
        object_pos=floats(n, n_objects, 3),
        object_quat=floats(n, n_objects, 4),
        clamped=rng.random((n, 2)) < 0.5,
    )


def _expected(rows: list[int], batch: FrameBatch, robots: list[Robot], t_server: float) -> bytes:
    """What the shard published before: each message a dict, its arrays float32, through
    `bus.encode_state`."""
    out = []
    for j, robot in enumerate(robots):
        progress = robot.progress
        message = {
            "type": "state",
            "robot_id": robot.robot_id,
            "state": robot.state,
            "task": robot.task,
            "episode_id": robot.episode_id,
            "t_s": float(batch.t_s[j]),
            "seq": robot.last_seq,
            "t_client": robot.last_client_t,
            "t_server": t_server,
            **{
                name: getattr(batch, name)[j].astype(np.float32).reshape(-1)
                for name in FLOAT_ARRAYS
            },
            "clamped": batch.clamped[j],
            "subtasks_done": progress.done if progress else [],
            "success": bool(progress.success) if progress else False,
            "rejected": robot.rejected,
            "error": robot.last_error,
        }
        out.append(publish(robot.channel, bus.encode_state(message)))
    assert len(rows) == len(robots)
    return b"".join(out)


def test_messages_have_the_bytes_of_the_json_encoder_as_states_and_robots_change() -> None:
    rng = np.random.default_rng(5)
    robots = [Robot(bus.robot_id(0, i)) for i in range(30)]
    robots[3].progress = Progress(np.array([True, False, False]))
    robots[4].last_error = 'gripper: values must lie in [0, 1], got "\u00e9\n"'
    encoder = StateEncoder()
    batch = _batch(rng, 20)
    for step in range(6):
        rows = [int(i) for i in rng.permutation(30)[:20]]
        group = [robots[i] for i in rows]
        if step % 2:  # only some arrays change: the others' text is reused
            batch.qpos[:] = _batch(rng, 20).qpos
            batch.object_pos[::3] = _batch(rng, 20).object_pos[::3]
        else:
            batch = _batch(rng, 20)
        if step == 3:
            robots[rows[0]].state, robots[rows[1]].episode_id = "hold", None
            robots[rows[2]].rejected, robots[rows[2]].last_error = 2, "seq: expected"
            robots[3].progress = Progress(np.array([True, True, False]), success=True)
            batch.object_quat[0, 0, 1] = -batch.object_quat[0, 0, 1] or -0.0
        t_server = 1.7e12 + step * 10.3
        assert encoder.publishes(rows, batch, group, t_server) == _expected(
            rows, batch, group, t_server
        )


def test_a_robot_without_objects_and_a_group_of_one() -> None:
    rng = np.random.default_rng(1)
    encoder = StateEncoder()
    robot = Robot("s01-r000", state="idle", task=None, episode_id=None, last_seq=-1)
    for _ in range(2):
        batch = _batch(rng, 1, n_objects=0)
        encoded = encoder.publishes([0], batch, [robot], 12.5)
        assert encoded == _expected([0], batch, [robot], 12.5)
    message = orjson.loads(encoded.split(b"\r\n")[-2])
    assert message["object_pos"] == [] and message["seq"] == -1
