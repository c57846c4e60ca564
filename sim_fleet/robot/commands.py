"""Robot commands and their validation before they reach the physics.

A command sets, for both arms at once, any of: end-effector pose targets, gripper openings,
or joint targets (the policy mode). `parse_command` turns an untrusted mapping (decoded JSON or
msgpack) into a checked `RobotCommand` or raises `InvalidCommandError` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

COMMAND_FIELDS = {
    "pos": (2, 3),
    "quat": (2, 4),
    "gripper": (2,),
    "joints": (2, 6),
    "active": (2,),
}
# Shorter quaternions are refused: their direction is noise, not an orientation.
MIN_QUATERNION_NORM = 1e-6


class InvalidCommandError(ValueError):
    """A command was refused before reaching the robot.

    Attributes:
        reason: a human-readable explanation that names the offending field.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class RobotCommand:
    """A validated command for one robot; None leaves that part of the command unchanged.

    Attributes:
        pos: (2, 3) end-effector target positions in [m], world frame (left, right arm).
        quat: (2, 4) end-effector target orientations, unit quaternions (w, x, y, z).
        gripper: (2,) gripper opening commands in [0, 1]: 0 closes with full force, 1 opens.
        joints: (2, 6) joint targets in [rad]; puts the arms in joint mode (exclusive with pos
            and quat).
        active: (2,) which arms the pose or joint part applies to; an inactive arm keeps its
            previous target. Grippers are always set when `gripper` is given.
    """

    pos: np.ndarray | None = None
    quat: np.ndarray | None = None
    gripper: np.ndarray | None = None
    joints: np.ndarray | None = None
    active: np.ndarray | None = None
    # Set by `parse_command` only, so a command is not validated twice on its way in.
    _checked: bool = field(default=False, repr=False, compare=False)


def checked_array(
    name: str, value: Any, shape: tuple[int, ...], dtype: Any = np.float64
) -> np.ndarray:
    """A copy of `value` as an array of `shape`; float arrays must be finite.

    Raises:
        InvalidCommandError: naming `name`, on a wrong shape, a non-number or NaN/inf.
    """
    try:
        # A copy, so later changes to the caller's buffer cannot reach the controller.
        array = np.array(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidCommandError(f"{name}: expected numbers of shape {shape}") from exc
    if array.shape != shape:
        raise InvalidCommandError(f"{name}: expected shape {shape}, got {array.shape}")
    # Python's per-element check is cheaper than numpy's for a dozen numbers.
    if dtype is np.float64 and not all(map(math.isfinite, array.ravel().tolist())):
        raise InvalidCommandError(f"{name}: contains a non-finite number (NaN or inf)")
    return array


def unit_quaternions(name: str, quat: np.ndarray) -> np.ndarray:
    """(N, 4) finite quaternions (w, x, y, z) scaled to unit length, in place.

    Raises:
        InvalidCommandError: naming `name`, when one has (near) zero length.
    """
    norm = np.hypot.reduce(quat, axis=1)  # no overflow for large components
    if not norm.min() >= MIN_QUATERNION_NORM:
        raise InvalidCommandError(
            f"{name}: a quaternion has zero length; expected unit quaternions (w, x, y, z)"
        )
    quat /= norm[:, None]
    return quat


def _as_array(name: str, value: Any) -> np.ndarray:
    return checked_array(
        name, value, COMMAND_FIELDS[name], bool if name == "active" else np.float64
    )


def validate_command(command: RobotCommand) -> RobotCommand:
    """Check shapes, finiteness and ranges of a command and normalize its quaternions.

    Raises:
        InvalidCommandError: with the reason when the command is refused.
    """
    if command._checked:
        return command
    fields = {
        name: value for name in COMMAND_FIELDS if (value := getattr(command, name)) is not None
    }
    return parse_command(fields)


def parse_command(payload: Mapping[str, Any]) -> RobotCommand:
    """Validate an untrusted command mapping.

    Args:
        payload: mapping with any of the keys pos (2, 3), quat (2, 4), gripper (2,),
            joints (2, 6), active (2,); values are nested sequences or arrays.

    Returns:
        The validated command (its arrays are copies), quaternions normalized to unit length.

    Raises:
        InvalidCommandError: on an unknown key, a wrong shape, a non-finite number, a zero
            quaternion, a gripper value outside [0, 1], joints mixed with a pose target, or an
            empty command.
    """
    try:
        keys = payload.keys()
    except AttributeError:
        raise InvalidCommandError("command must be a mapping") from None
    if not COMMAND_FIELDS.keys() >= keys:
        unknown = sorted(keys - COMMAND_FIELDS.keys())
        raise InvalidCommandError(
            f"unknown field(s) {unknown}; valid fields are {sorted(COMMAND_FIELDS)}"
        )
    fields = {name: _as_array(name, value) for name, value in payload.items()}
    if len(fields) == ("active" in fields):
        raise InvalidCommandError("empty command: give at least one of pos, quat, gripper, joints")
    if "joints" in fields and ("pos" in fields or "quat" in fields):
        raise InvalidCommandError("joints cannot be combined with pos or quat")
    quat = fields.get("quat")
    if quat is not None:
        unit_quaternions("quat", quat)
    gripper = fields.get("gripper")
    if gripper is not None:
        low, high = gripper.tolist()
        if not (0.0 <= low <= 1.0 and 0.0 <= high <= 1.0):
            raise InvalidCommandError(f"gripper: values must lie in [0, 1], got {gripper}")
    return RobotCommand(**fields, _checked=True)


# The fields a target batch may set: those whose checks need no other field of the command.
BATCH_FIELDS = ("pos", "quat", "gripper")


@dataclass(frozen=True, slots=True)
class TargetBatch:
    """Validated pose and gripper targets of m commands, one robot each; None leaves that
    part unchanged for every robot of the batch. Both arms are addressed (no ``active``).

    Attributes:
        pos: (m, 2, 3) end-effector target positions in [m], world frame.
        quat: (m, 2, 4) end-effector target orientations, unit quaternions (w, x, y, z).
        gripper: (m, 2) gripper opening commands in [0, 1].
    """

    pos: np.ndarray | None = None
    quat: np.ndarray | None = None
    gripper: np.ndarray | None = None


def parse_target_batch(values: Mapping[str, list[Any]]) -> TargetBatch | None:
    """Validate the same fields of m commands at once, as `parse_command` does one by one.

    Args:
        values: for each field given (some of ``BATCH_FIELDS``, at least one), the m
            commands' untrusted values, in one order.

    Returns:
        The checked arrays (copies), quaternions normalized to unit length exactly as
        `parse_command` normalizes them; None when `parse_command` would refuse any of the
        commands (it then gives the reason, one command at a time).
    """
    arrays: dict[str, np.ndarray] = {}
    for name, column in values.items():
        try:
            array = np.array(column, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            return None
        if array.shape != (len(column), *COMMAND_FIELDS[name]):
            return None
        arrays[name] = array
    if not arrays or not all(np.isfinite(array).all() for array in arrays.values()):
        return None
    quat = arrays.get("quat")
    if quat is not None:
        norm = np.hypot.reduce(quat, axis=2)  # per quaternion, as `unit_quaternions`
        if not norm.min() >= MIN_QUATERNION_NORM:
            return None
        quat /= norm[:, :, None]
    gripper = arrays.get("gripper")
    if gripper is not None and not ((gripper >= 0.0) & (gripper <= 1.0)).all():
        return None
    return TargetBatch(**arrays)
