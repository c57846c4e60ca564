"""The tutor socket's messages are checked in full before anything acts on them."""

from __future__ import annotations

import json
from typing import Any

import pytest
from pydantic import ValidationError

from backend.teleop.schemas import MAX_SEQ, CommandMessage, client_message

STILL = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]


def _command(**fields: Any) -> CommandMessage:
    message = client_message.validate_json(
        json.dumps({"type": "command", "seq": 1, "t_client": 0.0, **fields})
    )
    assert isinstance(message, CommandMessage)
    return message


def test_quaternions_come_out_normalized() -> None:
    command = _command(kind="hand", hand_pos=STILL, hand_quat=[[2.0, 0, 0, 0], [0, 0, 3e200, 0]])
    assert command.hand_quat == [[1.0, 0, 0, 0], [0, 0, 1.0, 0]]
    assert _command(kind="target", quat=[[0, 0, 0, 0.5], [1, 1, 1, 1]]).quat == [
        [0, 0, 0, 1.0],
        [0.5, 0.5, 0.5, 0.5],
    ]


@pytest.mark.parametrize(
    ("fields", "reason"),
    [
        ({"kind": "hand", "hand_pos": STILL, "hand_quat": [[0, 0, 0, 0], [1, 0, 0, 0]]}, "zero"),
        ({"kind": "target", "quat": [[1, 0, 0, 0], [1e-9, 0, 0, 0]]}, "quaternion 1 has zero"),
        ({"kind": "hand", "hand_pos": STILL}, "needs ['hand_quat']"),
        ({"kind": "delta", "gripper": [1, 1]}, "needs ['dpos']"),
        ({"kind": "target", "active": [True, True]}, "at least one of ['pos', 'quat', 'gripper']"),
        ({"kind": "target", "gripper": [1, 1], "dpos": STILL}, "['dpos'] do not belong"),
        ({"kind": "target", "gripper": [0.5, 1.5]}, "less than or equal to 1"),
        ({"kind": "target", "gripper": [1, 1], "seq": MAX_SEQ + 1}, "less than or equal to"),
        ({"kind": "target", "gripper": [1, 1], "seq": 2**64}, "less than or equal to"),
    ],
)
def test_bad_commands_are_refused_with_the_reason(fields: dict[str, Any], reason: str) -> None:
    with pytest.raises(ValidationError) as refused:
        _command(**fields)
    assert reason in str(refused.value)


def test_the_largest_seq_a_page_can_hold_exactly_is_accepted() -> None:
    assert _command(kind="target", gripper=[1, 1], seq=MAX_SEQ).seq == 2**53 - 1
