"""A tick's commands applied together leave the robots exactly as applied one by one."""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import redis

from sim_fleet.recording.process import RemoteEpisode
from sim_fleet.robot.commands import parse_command, parse_target_batch
from sim_fleet.robot.controller import FleetController
from sim_fleet.shard import Shard

N_ROBOTS = 12
CONTROLLER_ARRAYS = (
    "target_pos",
    "target_quat",
    "clamped",
    "joint_target",
    "mode",
    "q_cmd",
    "gripper_cmd",
    "last_command_s",
    "holding",
    "residual",
)
# The fields of plain target commands, the common ones more often.
FIELD_SETS = [
    ("pos", "gripper"),
    ("pos", "gripper"),
    ("pos", "quat", "gripper"),
    ("pos",),
    ("quat",),
    ("gripper",),
    ("quat", "gripper"),
]
SLOT_FIELDS = (
    "state",
    "last_seq",
    "last_client_t",
    "rejected",
    "last_error",
    "fresh_command",
    "last_command_tick",
    "policy_uncertainty",
)


@pytest.fixture()
def shards(redis_client: redis.Redis, tmp_path: Path) -> Iterator[tuple[Shard, Shard]]:
    """Two shards of N_ROBOTS alike: one applies commands one by one, one in batches."""
    pair = tuple(
        Shard(redis_client, shard=n, n_robots=N_ROBOTS, episodes_dir=tmp_path / f"e{n}")
        for n in (0, 1)
    )
    for shard in pair:
        for slot in shard.slots:
            shard.world.reset(slot.index, seed=slot.index)
            # Most robots driven by their session, some held (policy or teleop), some idle.
            slot.state = ("teleop", "hold", "idle", "policy", "teleop")[slot.index % 5]
            slot.mode = "policy" if slot.index % 4 == 1 else "teleop"
            slot.session = f"S{slot.index}"
            # A stand-in for the episode: the commands to record are compared, not written.
            slot.recorder = cast(RemoteEpisode, f"episode-{slot.index}")
    yield pair[0], pair[1]
    for shard in pair:
        for slot in shard.slots:
            slot.recorder = None
        shard.close()


def _quat(rng: random.Random) -> list[list[float]]:
    return [[rng.uniform(-1.0, 1.0) for _ in range(4)] for _ in range(2)]


def _command(rng: random.Random, slot_index: int, seq: int) -> dict[str, Any]:
    """A bus command as tutors and policies send them, and now and then a bad one."""
    pos = [[rng.uniform(0.1, 0.95), rng.uniform(-0.7, 0.7), rng.uniform(0.6, 1.5)] for _ in "lr"]
    payload: dict[str, Any] = {
        "seq": seq,
        "session": f"S{slot_index}",
        "t_client": rng.uniform(0.0, 1e12),
        "kind": "target",
    }
    fields = rng.choice(FIELD_SETS)
    values = {"pos": pos, "quat": _quat(rng), "gripper": [rng.random(), rng.random()]}
    payload.update({name: values[name] for name in fields})
    if rng.random() < 0.3:
        payload["t_api"] = rng.uniform(0.0, 1e9)
    if rng.random() < 0.2:
        payload["uncertainty"] = rng.random()
    if rng.random() < 0.25:
        bad = rng.choice(
            [
                ("pos", [[float("nan"), 0.0, 1.0], [0.4, -0.2, 1.0]]),
                ("pos", [1.0, 2.0, 3.0]),
                ("pos", [[0.4, 0.2], [0.4, -0.2]]),
                ("pos", "up"),
                ("quat", [[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]),
                ("quat", [[1e-9, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]),
                ("gripper", [1.5, 0.0]),
                ("gripper", [-0.1, 0.0]),
                ("gripper", [float("inf"), 0.0]),
                ("session", "intruder"),
                ("seq", -1),
                ("seq", "7"),
                ("seq", True),
                ("seq", max(0, seq - 5)),  # stale
                ("t_client", float("nan")),
                ("t_client", 3),
                ("kind", "delta"),
                ("kind", "fly"),
                ("joints", [[0.1] * 6, [0.0] * 6]),
                ("active", [True, False]),
                ("dpos", [[0.01, 0.0, 0.0], [0.0, 0.0, 0.0]]),
            ]
        )
        payload[bad[0]] = bad[1]
        if bad == ("kind", "delta"):
            payload["dpos"] = [[0.01, 0.0, 0.0], [0.0, 0.0, 0.0]]
        if bad[0] == "joints":
            for name in ("pos", "quat"):
                payload.pop(name, None)
    if rng.random() < 0.05:
        for name in ("pos", "quat", "gripper"):
            payload.pop(name, None)  # an empty command
    return payload


def _recorded(shard: Shard) -> list[tuple[Any, ...]]:
    return [(str(entry[0]), *entry[1:]) for entry in shard._commands_to_record]


def _assert_same(one_by_one: Shard, batched: Shard) -> None:
    a, b = one_by_one.world.controller, batched.world.controller
    for name in CONTROLLER_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name
    for slot_a, slot_b in zip(one_by_one.slots, batched.slots, strict=True):
        for name in SLOT_FIELDS:
            assert getattr(slot_a, name) == getattr(slot_b, name), (slot_a.index, name)
        assert slot_a.hand == slot_b.hand
    assert one_by_one.clock.command_age_ms == batched.clock.command_age_ms
    assert _recorded(one_by_one) == _recorded(batched)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_command_streams_leave_the_same_state_in_batches_as_one_by_one(
    shards: tuple[Shard, Shard], seed: int
) -> None:
    one_by_one, batched = shards
    rng = random.Random(seed)
    for tick in range(40):
        robots = rng.sample(range(N_ROBOTS), rng.randint(0, N_ROBOTS))
        payloads = {i: _command(rng, i, seq=tick + 1) for i in robots}
        arrived_s = 1000.0 + tick
        for slot_index, payload in payloads.items():
            one_by_one._apply_command(one_by_one.slots[slot_index], dict(payload), arrived_s)
        batched._apply_commands(
            {batched.slots[i].robot_id: dict(p) for i, p in payloads.items()}, arrived_s
        )
        _assert_same(one_by_one, batched)
        for shard in shards:
            shard.world.step()  # the robots' times move on
            shard.tick += 1
    assert sum(slot.rejected for slot in batched.slots) > 0
    assert sum(slot.last_seq > 0 for slot in batched.slots) > 0
    assert batched.world.controller.clamped.any()


def test_a_batch_with_one_bad_command_still_applies_the_others(
    shards: tuple[Shard, Shard],
) -> None:
    _, shard = shards
    good = [[0.4, 0.2, 1.0], [0.4, -0.2, 1.0]]
    latest = {
        shard.slots[i].robot_id: {"seq": 1, "session": f"S{i}", "pos": good, "gripper": [0, 1]}
        for i in (0, 3, 4)
    }
    latest[shard.slots[3].robot_id]["gripper"] = [2.0, 1.0]
    shard._apply_commands(latest, 0.0)
    assert [shard.slots[i].last_seq for i in (0, 3, 4)] == [1, -1, 1]
    assert "gripper: values must lie in [0, 1]" in (shard.slots[3].last_error or "")
    assert np.array_equal(shard.world.controller.target_pos[[0, 4]], [good, good])


def test_parse_target_batch_normalizes_as_parse_command_does() -> None:
    rng = random.Random(5)
    quats = [_quat(rng) for _ in range(50)]
    batch = parse_target_batch({"quat": quats})
    assert batch is not None and batch.quat is not None
    one_by_one = np.stack([cast(np.ndarray, parse_command({"quat": q}).quat) for q in quats])
    assert batch.quat.tobytes() == one_by_one.tobytes()


def test_apply_targets_leaves_the_state_apply_leaves() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(0.0, 1.4, (6, 2, 3))
    grippers = rng.uniform(0.0, 1.0, (6, 2))
    rows, t_s = np.array([5, 0, 2, 7, 1, 3]), np.linspace(0.1, 0.6, 6)
    one_by_one, batched = FleetController(8), FleetController(8)
    for k, i in enumerate(rows):
        one_by_one.apply(int(i), parse_command({"pos": pos[k], "gripper": grippers[k]}), t_s[k])
    batch = parse_target_batch({"pos": list(pos), "gripper": list(grippers)})
    assert batch is not None
    batched.apply_targets(rows, batch, t_s)
    for name in CONTROLLER_ARRAYS:
        assert getattr(one_by_one, name).tobytes() == getattr(batched, name).tobytes(), name
    assert batched.clamped.any()
