"""The ``state`` messages of a group of robots, written as PUBLISH commands. No I/O.

A message has the bytes `bus.encode_state` writes for the same message (docs/protocol.md),
at a fraction of its cost. Most of a message is float32 numbers, about a hundred per robot,
and formatting them is most of the work; so the numbers of a group are formatted one array
at a time for all its robots in one orjson call, and an array whose float32 values are those
of the robot's previous message (objects at rest, an orientation target nobody changes)
reuses the text written then. So does the text that changes only with the control plane
(state, task, episode, progress, refusals).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import orjson

from sim_fleet.frames import FrameBatch

# The float arrays of a state message, in its order; `clamped` (bool) comes after them.
FLOAT_ARRAYS = (
    "ee_pos",
    "ee_quat",
    "target_pos",
    "target_quat",
    "gripper",
    "qpos",
    "qvel",
    "object_pos",
    "object_quat",
)
# Written afresh for every message; the objects' poses (most often at rest) are reused.
_ARMS = FLOAT_ARRAYS[:7]
_NUMPY = orjson.OPT_SERIALIZE_NUMPY
# What comes before each float array's numbers, and last before `clamped` (each array's
# text, `_rows`, ends with the "]," after it).
_SEPARATORS = [b'"%s":[' % name.encode() for name in FLOAT_ARRAYS[1:]] + [b'"clamped":']
_CLAMPED = [orjson.dumps([bool(code & 2), bool(code & 1)]) for code in range(4)]


class Progress(Protocol):
    """An episode's progress as a state message shows it."""

    @property
    def done(self) -> np.ndarray:
        """(S,) bool, one flag per subtask."""

    @property
    def success(self) -> bool: ...


class RobotStatus(Protocol):
    """What a robot's state message says besides its time and arrays (docs/protocol.md),
    and where it goes."""

    @property
    def robot_id(self) -> str: ...
    @property
    def channel(self) -> bytes: ...
    @property
    def state(self) -> str: ...
    @property
    def task(self) -> str | None: ...
    @property
    def episode_id(self) -> str | None: ...
    @property
    def last_seq(self) -> int: ...
    @property
    def last_client_t(self) -> float:
        """The last applied command's client time in [ms]."""

    @property
    def progress(self) -> Progress | None: ...
    @property
    def rejected(self) -> int: ...
    @property
    def last_error(self) -> str | None: ...


def _rows(values: np.ndarray) -> list[bytes]:
    """The numbers of each row of (n, m) values as orjson writes them (one call for all),
    each followed by ``],`` (what follows an array in a state message)."""
    # "[[a,b],[c,d]]" splits at "[" into "", "", "a,b],", "c,d]]": a one-byte separator
    # splits faster than "],[", and only the last row needs mending.
    rows = orjson.dumps(values, option=_NUMPY).split(b"[")[2:]
    if rows:
        rows[-1] = rows[-1][:-1] + b","
    return rows


def _numbers(values: np.ndarray) -> list[bytes]:
    """(n,) numbers, each as orjson writes it (one call for all)."""
    text = orjson.dumps(values, option=_NUMPY)
    return text[1:-1].split(b",") if len(values) else []


class StateEncoder:
    """Writes the state messages of a shard's robots, known by their index in the shard."""

    def __init__(self) -> None:
        # Each robot's control-plane part of its last message, and the text of that part:
        # PUBLISH and the channel; the message's opening up to `t_s`; its closing after
        # `clamped`.
        self._status_key: dict[int, tuple[Any, ...]] = {}
        self._texts: dict[int, tuple[bytes, bytes, bytes]] = {}
        # The float32 bits of the objects' poses in each robot's last message (a row per
        # robot index), and their text.
        self._object_bits = np.zeros((0, 0), dtype=np.uint32)
        self._object_written = np.zeros(0, dtype=bool)
        self._object_texts: dict[int, tuple[bytes, bytes]] = {}

    def publishes(
        self,
        rows: Sequence[int],
        batch: FrameBatch,
        robots: Sequence[RobotStatus],
        t_server_ms: float,
    ) -> bytes:
        """``PUBLISH`` commands (RESP) of the state messages of the robots ``rows``.

        Args:
            rows: robot indexes, n of them.
            batch: their state, row j is robot ``rows[j]`` (`World.frame_batch`).
            robots: (n,) the rest of each message, in the same order.
            t_server_ms: the wall clock in [ms] the messages carry as ``t_server``.
        """
        index = np.asarray(rows, dtype=np.intp)
        n = len(index)
        arms = [_rows(getattr(batch, name).reshape(n, -1).astype(np.float32)) for name in _ARMS]
        clamped = (batch.clamped[:, 0] * 2 + batch.clamped[:, 1]).tolist()
        # The group's wall clock, and the opening of the first array after it.
        t_server = b',"t_server":' + orjson.dumps(t_server_ms) + b',"ee_pos":['
        out: list[bytes] = []
        s = _SEPARATORS
        for i, robot, t_s, clamp, objects, a0, a1, a2, a3, a4, a5, a6 in zip(
            index.tolist(),
            robots,
            _numbers(batch.t_s),
            clamped,
            self._object_text(index, batch),
            *arms,
            strict=True,
        ):
            progress = robot.progress
            key = (
                robot.state,
                robot.task,
                robot.episode_id,
                robot.rejected,
                robot.last_error,
                None if progress is None else (progress.done.tobytes(), progress.success),
            )
            if key != self._status_key.get(i):
                self._write_status(i, robot, key)
            publish, opening, closing = self._texts[i]
            message = b"".join(
                (
                    opening,
                    t_s,
                    b',"seq":%d,"t_client":' % robot.last_seq,
                    orjson.dumps(robot.last_client_t),
                    t_server,
                    a0, s[0], a1, s[1], a2, s[2], a3, s[3], a4, s[4], a5, s[5], a6, s[6],
                    objects[0], s[7], objects[1], s[8],
                    _CLAMPED[clamp],
                    closing,
                )
            )  # fmt: skip
            out += (publish, b"$%d\r\n" % len(message), message, b"\r\n")
        return b"".join(out)

    def _write_status(self, i: int, robot: RobotStatus, key: tuple[Any, ...]) -> None:
        self._status_key[i] = key
        progress = robot.progress
        opening = {
            "type": "state",
            "robot_id": robot.robot_id,
            "state": robot.state,
            "task": robot.task,
            "episode_id": robot.episode_id,
        }
        closing = {
            "subtasks_done": [] if progress is None else progress.done,
            "success": False if progress is None else bool(progress.success),
            "rejected": robot.rejected,
            "error": robot.last_error,
        }
        channel = robot.channel
        self._texts[i] = (
            b"*3\r\n$7\r\nPUBLISH\r\n$%d\r\n%b\r\n" % (len(channel), channel),
            orjson.dumps(opening)[:-1] + b',"t_s":',
            b"," + orjson.dumps(closing, option=_NUMPY)[1:],
        )

    def _object_text(self, index: np.ndarray, batch: FrameBatch) -> list[tuple[bytes, bytes]]:
        """The text of ``object_pos`` and ``object_quat`` of robots ``index`` (n of them),
        rewritten where their float32 values changed since the robot's last message."""
        n = len(index)
        pos = batch.object_pos.reshape(n, -1).astype(np.float32)
        quat = batch.object_quat.reshape(n, -1).astype(np.float32)
        # Bits, not values: -0.0 and 0.0 are written apart.
        bits = np.concatenate((pos.view(np.uint32), quat.view(np.uint32)), axis=1)
        size = max(len(self._object_written), int(index.max(initial=-1)) + 1)
        if self._object_bits.shape != (size, bits.shape[1]):
            self._object_bits = np.zeros((size, bits.shape[1]), dtype=np.uint32)
            self._object_written = np.zeros(size, dtype=bool)
        changed = (bits != self._object_bits[index]).any(axis=1) | ~self._object_written[index]
        which = np.flatnonzero(changed)
        if len(which):
            rows = index[which]
            self._object_bits[rows] = bits[which]
            self._object_written[rows] = True
            pos_text = _rows(pos[which])
            quat_text = _rows(quat[which])
            texts = self._object_texts
            for i, pair in zip(rows.tolist(), zip(pos_text, quat_text, strict=True), strict=True):
                texts[i] = pair
        return [self._object_texts[i] for i in index.tolist()]
