"""Translation between tutor-protocol messages (docs/protocol.md) and the simulator's types.

A bot sees the robot only through ``state`` messages; `frame_from_state` rebuilds the
`RobotFrame` the scripted planner reads from them, and `command_message` turns the planner's
`RobotCommand` into a ``command`` message of kind ``target``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from sim_fleet.frames import RobotFrame
from sim_fleet.robot.commands import RobotCommand


class MalformedStateError(ValueError):
    """A ``state`` message lacks a field or has one of the wrong size; names the field."""


# Fixed-size fields of a state: name, shape, number of values. The others have a row count
# per robot.
_FIXED: tuple[tuple[str, tuple[int, ...], int], ...] = (
    ("ee_pos", (2, 3), 6),
    ("ee_quat", (2, 4), 8),
    ("gripper", (2,), 2),
    ("target_pos", (2, 3), 6),
    ("target_quat", (2, 4), 8),
)
_ROWS: tuple[tuple[str, int], ...] = (("object_pos", 3), ("object_quat", 4))


def _field(message: Mapping[str, Any], name: str) -> list[Any]:
    try:
        values = message[name]
    except KeyError:
        raise MalformedStateError(f"state message has no {name!r}") from None
    if not isinstance(values, list):
        raise MalformedStateError(f"state field {name!r}: expected a flat list of numbers")
    return values


def frame_from_state(message: Mapping[str, Any]) -> RobotFrame:
    """The robot frame a ``state`` message describes.

    The numeric fields are converted in one array and handed out as views of it (a bot
    rebuilds 30 frames a second). Joint velocities are taken from ``qvel`` when present,
    else zeros of qpos' shape.

    Raises:
        MalformedStateError: naming the missing or mis-sized field.
    """
    qpos = _field(message, "qpos")
    parts: list[list[Any]] = [qpos]
    shapes: list[tuple[str, tuple[int, ...], int]] = [("qpos", (len(qpos),), len(qpos))]
    for name, shape, size in _FIXED:
        values = _field(message, name)
        if len(values) != size:
            raise MalformedStateError(
                f"state field {name!r}: expected a flat list of numbers of shape {shape}"
            )
        parts.append(values)
        shapes.append((name, shape, size))
    for name, width in _ROWS:
        values = _field(message, name)
        if len(values) % width:
            raise MalformedStateError(
                f"state field {name!r}: expected a flat list of numbers of shape (-1, {width})"
            )
        parts.append(values)
        shapes.append((name, (len(values) // width, width), len(values)))
    qvel = message.get("qvel")
    has_qvel = isinstance(qvel, list) and len(qvel) == len(qpos)
    if has_qvel:
        parts.append(qvel)  # type: ignore[arg-type]
        shapes.append(("qvel", (len(qpos),), len(qpos)))
    try:
        flat = np.array([v for values in parts for v in values], dtype=float)
    except (TypeError, ValueError):
        raise MalformedStateError("state message: array fields must hold numbers") from None
    arrays: dict[str, np.ndarray] = {}
    start = 0
    for name, shape, size in shapes:
        arrays[name] = flat[start : start + size].reshape(shape)
        start += size
    clamped = np.asarray(message.get("clamped", [False, False]), dtype=bool).reshape(2)
    return RobotFrame(
        t_s=float(message.get("t_s", 0.0)),
        qpos=arrays["qpos"],
        qvel=arrays["qvel"] if has_qvel else np.zeros(len(qpos)),
        ee_pos=arrays["ee_pos"],
        ee_quat=arrays["ee_quat"],
        gripper=arrays["gripper"],
        target_pos=arrays["target_pos"],
        target_quat=arrays["target_quat"],
        object_pos=arrays["object_pos"],
        object_quat=arrays["object_quat"],
        clamped=clamped,
    )


def command_message(command: RobotCommand, seq: int, t_client_ms: float) -> dict[str, Any]:
    """A ``command`` message of kind ``target`` carrying the command's pose and gripper parts.

    Arrays stay numpy float32 (about 7 significant digits, 0.1 µm at 1 m); serialize with
    ``orjson.OPT_SERIALIZE_NUMPY``, which writes them as nested lists.

    Args:
        command: the planner's command; None parts are left out.
        seq: the session's increasing command number.
        t_client_ms: the client's wall clock in [ms], echoed back in ``state``.
    """
    message: dict[str, Any] = {
        "type": "command",
        "kind": "target",
        "seq": seq,
        "t_client": t_client_ms,
    }
    for name in ("pos", "quat", "gripper"):
        value = getattr(command, name)
        if value is not None:
            message[name] = np.asarray(value, dtype=np.float32)
    if command.active is not None:
        message["active"] = np.asarray(command.active, dtype=bool).tolist()
    return message
