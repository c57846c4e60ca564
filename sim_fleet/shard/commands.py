"""Teleop and policy commands: a bus command checked in full and turned into a robot
command, through the clutch mapping for operator hand poses. No I/O."""

from __future__ import annotations

import contextlib
import math
from typing import Any

import numpy as np

from sim_fleet.robot import teleop_mapping
from sim_fleet.robot.commands import (
    BATCH_FIELDS,
    InvalidCommandError,
    RobotCommand,
    checked_array,
    parse_command,
    unit_quaternions,
)
from sim_fleet.shard.rates import MAX_SEQ

HandStates = list[teleop_mapping.TeleopState | None]


def _pose(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    return teleop_mapping.pose_matrix(np.asarray(pos, float), np.asarray(quat, float))


def seq_and_client_time(payload: dict[str, Any]) -> tuple[int, float]:
    """A bus command's ``seq`` (an integer in [0, 2^63)) and ``t_client`` in [ms] (finite).

    Raises:
        InvalidCommandError: naming the field.
    """
    seq = payload.get("seq")
    raw = payload.get("t_client", 0.0)
    # What the bus carries (exact int and float): the checks below, without their cost.
    if type(seq) is int and 0 <= seq < MAX_SEQ and type(raw) is float and math.isfinite(raw):
        return seq, raw
    if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < MAX_SEQ:
        raise InvalidCommandError(f"seq: expected an integer in [0, 2^63), got {seq!r:.40}")
    t_client = math.nan
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        with contextlib.suppress(OverflowError):  # an integer beyond the float range
            t_client = float(raw)
    if not math.isfinite(t_client):
        raise InvalidCommandError(f"t_client: expected a finite number in [ms], got {raw!r:.40}")
    return seq, t_client


def plain_target_fields(payload: dict[str, Any]) -> tuple[str, ...] | None:
    """The fields a ``target`` command sets, when each is one of ``BATCH_FIELDS`` (so
    `parse_target_batch` can check it together with other robots' commands); None for any
    other command (another kind, ``joints`` or ``active``, nothing set), which
    `to_robot_command` takes one at a time."""
    if payload.get("kind", "target") != "target" or "joints" in payload or "active" in payload:
        return None
    fields = tuple([name for name in BATCH_FIELDS if name in payload])  # a list: cheaper
    return fields or None


def uncertainty(payload: dict[str, Any]) -> float | None:
    """A policy command's ``uncertainty`` (the spread of its chunk), if a finite number."""
    value = payload.get("uncertainty")
    if value is None:  # a teleop command's: no spread sent
        return None
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def to_robot_command(
    payload: dict[str, Any],
    target_pos: np.ndarray,
    target_quat: np.ndarray,
    hand: HandStates,
) -> tuple[RobotCommand, HandStates | None]:
    """Turn a bus command into a robot command, checked in full; changes nothing.

    Kinds: ``target`` (absolute pos/quat/gripper/joints), ``delta`` (dpos (2, 3) in [m]
    added to the current targets) and ``hand`` (operator hand poses mapped one-to-one
    through the clutch mapping of `teleop_mapping`).

    Args:
        payload: the command as it came off the bus.
        target_pos: (2, 3) the robot's current end-effector targets in [m].
        target_quat: (2, 4) their orientations (w, x, y, z).
        hand: the clutch mapping state of each arm (None: not begun).

    Returns:
        The command, and for ``hand`` the clutch mapping states it leads to (the caller
        keeps them once the command is applied), else None.

    Raises:
        InvalidCommandError: with the reason (also KeyError for a missing field).
    """
    kind = payload.get("kind", "target")
    body = {k: payload[k] for k in ("pos", "quat", "gripper", "joints", "active") if k in payload}
    if kind == "target":
        return parse_command(body), None
    if kind == "delta":
        dpos = checked_array("dpos", payload["dpos"], (2, 3))
        body["pos"] = target_pos + dpos
        return parse_command(body), None
    if kind == "hand":
        hand_pos = checked_array("hand_pos", payload["hand_pos"], (2, 3))
        hand_quat = unit_quaternions(
            "hand_quat", checked_array("hand_quat", payload["hand_quat"], (2, 4))
        )
        clutch = checked_array("clutch", payload.get("clutch", [False, False]), (2,), bool)
        targets_pos, targets_quat = target_pos.copy(), target_quat.copy()
        states = list(hand)
        for arm in range(2):
            pose = _pose(hand_pos[arm], hand_quat[arm])
            state = states[arm]
            if state is None:
                state = teleop_mapping.begin(pose, _pose(targets_pos[arm], targets_quat[arm]))
            state = (
                teleop_mapping.clutch_down(state, pose)
                if clutch[arm]
                else teleop_mapping.clutch_up(state, pose)
            )
            states[arm] = state
            targets_pos[arm], targets_quat[arm] = teleop_mapping.pose_parts(
                teleop_mapping.robot_target(state, pose)
            )
        body["pos"], body["quat"] = targets_pos, targets_quat
        return parse_command(body), states
    raise InvalidCommandError(f"unknown command kind {kind!r}; expected target, delta or hand")
