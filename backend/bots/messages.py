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


def _array(message: Mapping[str, Any], name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Field `name` as an array of `shape`; a leading -1 means any number of rows."""
    try:
        values = np.array(message[name], dtype=float)
        return values.reshape(shape)
    except KeyError:
        raise MalformedStateError(f"state message has no {name!r}") from None
    except (TypeError, ValueError):
        raise MalformedStateError(
            f"state field {name!r}: expected a flat list of numbers of shape {shape}"
        ) from None


def frame_from_state(message: Mapping[str, Any]) -> RobotFrame:
    """The robot frame a ``state`` message describes.

    Joint velocities are not part of the message; they are zeros of qpos' shape.

    Raises:
        MalformedStateError: naming the missing or mis-sized field.
    """
    qpos = _array(message, "qpos", (-1,))
    clamped = np.asarray(message.get("clamped", [False, False]), dtype=bool).reshape(2)
    return RobotFrame(
        t_s=float(message.get("t_s", 0.0)),
        qpos=qpos,
        qvel=np.zeros_like(qpos),
        ee_pos=_array(message, "ee_pos", (2, 3)),
        ee_quat=_array(message, "ee_quat", (2, 4)),
        gripper=_array(message, "gripper", (2,)),
        target_pos=_array(message, "target_pos", (2, 3)),
        target_quat=_array(message, "target_quat", (2, 4)),
        object_pos=_array(message, "object_pos", (-1, 3)),
        object_quat=_array(message, "object_quat", (-1, 4)),
        clamped=clamped,
    )


def command_message(command: RobotCommand, seq: int, t_client_ms: float) -> dict[str, Any]:
    """A ``command`` message of kind ``target`` carrying the command's pose and gripper parts.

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
    for name in ("pos", "quat", "gripper", "active"):
        value = getattr(command, name)
        if value is not None:
            message[name] = np.round(value, 6).tolist() if name != "active" else value.tolist()
    return message
