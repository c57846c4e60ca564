"""The fast path of the ``target`` command relays exactly what the full model would relay."""

from __future__ import annotations

import json
import random
from typing import Any

import numpy as np
import orjson
import pytest
from pydantic import ValidationError

from backend.teleop.schemas import MAX_SEQ, CommandMessage, client_message
from backend.teleop.target_command import target_payload
from bots.messages import command_message
from sim_fleet import bus
from sim_fleet.robot.commands import RobotCommand


def _model_payload(raw: str) -> dict[str, Any] | None:
    """What the router relays after full validation; None where the model refuses."""
    try:
        message = client_message.validate_json(raw)
    except ValidationError:
        return None
    if not isinstance(message, CommandMessage):
        return None
    return message.model_dump(exclude_none=True, exclude={"type"})


def _assert_same_as_model(raw: str) -> dict[str, Any] | None:
    fast, model = target_payload(raw), _model_payload(raw)
    if fast is not None:
        assert model is not None, f"the fast path accepted what the model refuses: {raw}"
        assert list(fast) == list(model)
        # The bytes published to Redis are the same, floats and key order included.
        assert bus.pack(fast) == bus.pack(model), raw
    return fast


def _random_target(rng: random.Random) -> dict[str, Any]:
    def number() -> float | int:
        return rng.choice([rng.uniform(-2, 2), rng.randint(-3, 3), 0.0, -0.0, 1e-300])

    message: dict[str, Any] = {"type": "command", "kind": "target"}
    message["seq"] = rng.choice([0, 1, rng.randint(0, MAX_SEQ), MAX_SEQ])
    message["t_client"] = rng.choice([rng.uniform(0, 2e12), rng.randint(0, 2**40), 0])
    parts = rng.sample(["pos", "quat", "gripper", "active"], rng.randint(1, 4))
    for part in parts:
        if part == "pos":
            message[part] = [[number() for _ in range(3)] for _ in range(2)]
        elif part == "quat":
            message[part] = [[number() for _ in range(4)] for _ in range(2)]
        elif part == "gripper":
            message[part] = [rng.choice([rng.random(), 0, 1, 1.0]) for _ in range(2)]
        else:
            message[part] = [rng.random() < 0.5, rng.random() < 0.5]
    keys = list(message)
    rng.shuffle(keys)  # clients write the keys in any order
    return {key: message[key] for key in keys}


def test_random_target_commands_relay_the_model_payload() -> None:
    rng = random.Random(7)
    taken = accepted = 0
    for _ in range(3000):
        raw = json.dumps(_random_target(rng))
        taken += _assert_same_as_model(raw) is not None
        accepted += _model_payload(raw) is not None
    # Every command the model accepts here is one the fast path takes.
    assert taken == accepted > 2000


def test_the_bots_commands_take_the_fast_path() -> None:
    command = RobotCommand(
        pos=np.array([[0.31, 0.12, 0.25], [0.29, -0.14, 0.26]]),
        quat=np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.7071, 0.7071, 0.0]]),
        gripper=np.array([1.0, 0.35]),
        active=np.array([True, False]),
    )
    raw = orjson.dumps(command_message(command, 41, 1.7e12), option=orjson.OPT_SERIALIZE_NUMPY)
    payload = _assert_same_as_model(raw.decode())
    assert payload is not None
    assert payload["quat"][1] == pytest.approx([0.0, 2**-0.5, 2**-0.5, 0.0])


STILL = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
# A target command with seq 1 at t_client 0; the rest of the object follows.
T = '{"type": "command", "kind": "target", "seq": 1, "t_client": 0, '
UNUSUAL = [
    # Refused by the model: the fast path must not accept them.
    '{"type": "command", "kind": "target", "seq": 1, "t_client": 0}',
    T + '"active": [true, true]}',
    '{"type": "command", "kind": "target", "seq": -1, "t_client": 0, "gripper": [1, 1]}',
    f'{{"type": "command", "kind": "target", "seq": {MAX_SEQ + 1}, "t_client": 0, "pos": {STILL}}}',
    f'{{"type": "command", "kind": "target", "seq": {2**64}, "t_client": 0, "pos": {STILL}}}',
    T + '"gripper": [1.5, 1]}',
    T + '"gripper": [-0.1, 1]}',
    T + '"gripper": [1, 1, 1]}',
    T + '"gripper": [true, 1]}',
    T + '"gripper": ["1", 1]}',
    T + '"pos": [[0, 0], [0, 0, 0]]}',
    T + '"pos": [[0, 0, 1e400], [0, 0, 0]]}',
    T + '"quat": [[0, 0, 0, 0], [1, 0, 0, 0]]}',
    T + '"quat": [[1e-9, 0, 0, 0], [1, 0, 0, 0]]}',
    T + '"gripper": [1, 1], "dpos": [[0, 0, 0], [0, 0, 0]]}',
    T + '"gripper": [1, 1], "extra": 1}',
    '{"type": "command", "kind": "target", "seq": 1, "gripper": [1, 1]}',
    '{"type": "command", "kind": "target", "t_client": 0, "gripper": [1, 1]}',
    '{"type": "command", "kind": "target", "seq": 1, "t_client": true, "gripper": [1, 1]}',
    T + '"gripper": [1, 1], "active": [1, 0]}',
    T + '"gripper": [1, 1], "active": [true]}',
    T + '"gripper": [1, 1]',
    '[{"type": "command", "kind": "target", "seq": 1, "t_client": 0, "gripper": [1, 1]}]',
    # Accepted by the model, in ways left to it.
    '{"type": "command", "kind": "target", "seq": 1.0, "t_client": 0, "gripper": [1, 1]}',
    T + '"gripper": [1, 1], "pos": null}',
    '{"type": "command", "kind": "delta", "seq": 1, "t_client": 0, "dpos": [[0, 0, 0], [0, 0, 0]]}',
    '{"type": "ping", "t_client": 3}',
]


@pytest.mark.parametrize("raw", UNUSUAL)
def test_unusual_messages_are_left_to_the_model(raw: str) -> None:
    assert _assert_same_as_model(raw) is None


@pytest.mark.parametrize(
    "raw",
    [
        # Duplicate keys: the last one counts, for the model as for the fast path.
        T + '"seq": 2, "gripper": [1, 1]}',
        T + '"gripper": [0, 1], "gripper": [1, 0]}',
        T + '"quat": [[2, 0, 0, 0], [0, 0, 3e200, 0]]}',
        T + '"pos": [[0, 0, 18446744073709551616], [0, 0, 0]]}',
    ],
)
def test_edge_values_relay_the_model_payload(raw: str) -> None:
    assert _assert_same_as_model(raw) is not None
