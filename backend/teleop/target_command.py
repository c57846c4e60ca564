"""The hot ``target`` command checked without pydantic, for the tutor socket's fast path.

Almost every message a tutor sends is a ``command`` of kind ``target`` (30+ a second).
`target_payload` accepts only a message that `CommandMessage` would accept unchanged, and
returns exactly what its ``model_dump(exclude_none=True, exclude={"type"})`` returns: the
same keys in the same order, the same floats, quaternions normalized by the same function.
Anything else, malformed or merely unusual (an ``int`` written ``1.0``, a ``null`` part),
gives None, and the caller validates it in full: every error still comes from the model.
"""

from __future__ import annotations

import math
from typing import Any

import orjson

from backend.teleop.schemas import MAX_SEQ, unit_quaternions

# The model's field order, which is the order of the dumped payload's keys.
_PARTS = ("pos", "quat", "gripper", "active")
_KEYS = frozenset(("type", "seq", "t_client", "kind", *_PARTS))
_isfinite = math.isfinite


def _number(value: object) -> float | None:
    """A finite JSON number as the model's float; None for anything else (bools included)."""
    if type(value) is float:
        return value if _isfinite(value) else None
    if type(value) is int:
        return float(value)
    return None


def _row(value: object, length: int) -> list[float] | None:
    """`length` finite numbers, as floats; None for any other shape."""
    if type(value) is not list or len(value) != length:
        return None
    row = []
    for item in value:
        number = _number(item)
        if number is None:
            return None
        row.append(number)
    return row


def _vectors(value: object, length: int) -> list[list[float]] | None:
    """Two rows of `length` finite numbers; None for any other shape."""
    if type(value) is not list or len(value) != 2:
        return None
    first, second = _row(value[0], length), _row(value[1], length)
    if first is None or second is None:
        return None
    return [first, second]


def _gripper(value: object) -> list[float] | None:
    """Two openings in [0, 1], as floats; None otherwise."""
    pair = _row(value, 2)
    if pair is None or not (0.0 <= pair[0] <= 1.0 and 0.0 <= pair[1] <= 1.0):
        return None
    return pair


def _flags(value: object) -> list[bool] | None:
    """Two JSON booleans; None otherwise (the model's lax 0/1 and "true" are left to it)."""
    if type(value) is not list or len(value) != 2:
        return None
    first, second = value
    if type(first) is not bool or type(second) is not bool:
        return None
    return [first, second]


def target_payload(raw: str) -> dict[str, Any] | None:
    """The dumped `CommandMessage` of a plain ``target`` command, or None to validate in full.

    Args:
        raw: one text frame of the tutor socket.

    Returns:
        ``{"seq", "t_client", "kind", and the parts given of "pos", "quat", "gripper",
        "active"}`` in that order, with pos (2, 3) and quat (2, 4) as lists of floats, quat
        rows of unit length; None where the model must decide (and perhaps refuse).
    """
    try:
        message = orjson.loads(raw)
    except orjson.JSONDecodeError:
        return None
    if (
        type(message) is not dict
        or message.get("type") != "command"
        or message.get("kind") != "target"
        or not message.keys() <= _KEYS
    ):
        return None
    seq, t_client = message.get("seq"), _number(message.get("t_client"))
    if type(seq) is not int or not 0 <= seq <= MAX_SEQ or t_client is None:
        return None
    payload: dict[str, Any] = {"seq": seq, "t_client": t_client, "kind": "target"}
    if (value := message.get("pos")) is not None:
        if (pos := _vectors(value, 3)) is None:
            return None
        payload["pos"] = pos
    if (value := message.get("quat")) is not None:
        if (quat := _vectors(value, 4)) is None:
            return None
        try:
            payload["quat"] = unit_quaternions(quat)
        except (ValueError, ArithmeticError):
            return None
    if (value := message.get("gripper")) is not None:
        if (gripper := _gripper(value)) is None:
            return None
        payload["gripper"] = gripper
    if len(payload) == 3:
        return None  # no pos, quat or gripper: the model says what is missing
    if (value := message.get("active")) is not None:
        if (active := _flags(value)) is None:
            return None
        payload["active"] = active
    # A part given as null: the model accepts it (as absent); leave that rare case to it.
    if len(payload) != len(message) - 1:
        return None
    return payload
