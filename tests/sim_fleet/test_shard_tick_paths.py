"""The shard's per-tick choices (whose state goes out, who rests, how the physics is
grouped) are exactly those of the plain loops they replaced."""

from __future__ import annotations

import copy
import random
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import redis

from sim_fleet import bus
from sim_fleet.frames import FrameBatch
from sim_fleet.shard import Shard, bus_io
from sim_fleet.shard import shard as shard_module
from sim_fleet.shard.slot import RobotSlot

N_ROBOTS = 12
STATES = ("idle", "teleop", "policy", "hold", "resetting", "fault")


@dataclass
class Reference:
    """What `Shard._states_due` and `Shard._resting` read, for the reference loops."""

    slots: list[RobotSlot]
    tick: int
    idle_state_every: int
    state_credit_per_tick: float
    rest_step_every: int


def reference_states_due(shard: Reference) -> list[int]:
    """The loop `Shard._states_due` had: each field read through the slot every time."""
    publish_idle = shard.tick % shard.idle_state_every == 0
    fresh, owed = [], []
    for slot in shard.slots:
        if slot.driven():
            slot.state_credit += shard.state_credit_per_tick
            if slot.fresh_command:
                fresh.append(slot.index)
            elif slot.state_credit >= 1.0:
                owed.append(slot.index)
            else:
                continue
            slot.state_credit = max(0.0, slot.state_credit - 1.0)
            slot.fresh_command = False
        elif publish_idle:
            owed.append(slot.index)
    return fresh + owed


def reference_resting(shard: Reference) -> set[int]:
    tick, every = shard.tick, shard.rest_step_every
    return {
        slot.index
        for slot in shard.slots
        if slot.state == "idle"
        and slot.session is None
        and slot.mode != "policy"
        and tick >= slot.rests_from_tick
        and (tick + slot.index) % every
    }


@pytest.fixture()
def shard(redis_client: redis.Redis, tmp_path: Path) -> Iterator[Shard]:
    shard = Shard(redis_client, shard=7, n_robots=N_ROBOTS, episodes_dir=tmp_path)
    yield shard
    shard.close()


def _mutate(rng: random.Random, slots: Sequence[RobotSlot], tick: int) -> list[Any]:
    """A random change of the control plane and of the commands, as a list of edits."""
    edits: list[Any] = []
    for index in rng.sample(range(len(slots)), rng.randint(0, len(slots))):
        field, value = rng.choice(
            [
                ("state", rng.choice(STATES)),
                ("session", rng.choice([None, "S1"])),
                ("mode", rng.choice(["teleop", "policy"])),
                ("fresh_command", True),
                ("fresh_command", True),
                ("rests_from_tick", tick + rng.randint(-5, 5)),
            ]
        )
        edits.append((index, field, value))
    return edits


@pytest.mark.parametrize(("seed", "control_hz"), [(0, 100.0), (1, 100.0), (2, 30.0)])
def test_states_due_and_resting_choose_the_robots_the_reference_loops_chose(
    shard: Shard, seed: int, control_hz: float
) -> None:
    rng = random.Random(seed)
    shard._state_credit_per_tick = 30.0 / control_hz
    shard.rest_step_every = rng.choice([1, 3, 100])
    reference = Reference(
        [copy.copy(slot) for slot in shard.slots],
        0,
        shard.idle_state_every,
        shard._state_credit_per_tick,
        shard.rest_step_every,
    )
    chosen = 0
    for tick in range(400):
        shard.tick = reference.tick = tick
        for index, field, value in _mutate(rng, shard.slots, tick):
            setattr(shard.slots[index], field, value)
            setattr(reference.slots[index], field, value)
        due = shard._states_due()
        assert due == reference_states_due(reference), tick
        assert shard._resting() == reference_resting(reference), tick
        for slot, expected in zip(shard.slots, reference.slots, strict=True):
            assert slot.state_credit == expected.state_credit
            assert slot.fresh_command == expected.fresh_command
        chosen += len(due)
    assert chosen > 0


def _payload(rng: random.Random, slot: RobotSlot, seq: int) -> dict[str, Any]:
    return {
        "seq": seq,
        "session": slot.session,
        "t_client": 1.7e12 + seq,
        "pos": [[0.4 + rng.uniform(-0.1, 0.1), 0.2, 1.0], [0.4, -0.2, 1.0 + rng.uniform(0, 0.1)]],
        "gripper": [rng.random(), 1.0],
    }


def _run(
    shard: Shard, monkeypatch: pytest.MonkeyPatch, state_group: int, ticks: int
) -> list[tuple[list[int], FrameBatch]]:
    """Drive the shard's robots with the same random commands; every group of states it
    publishes, with their frames."""
    monkeypatch.setattr(shard_module, "STATE_GROUP", state_group)
    published: list[tuple[list[int], FrameBatch]] = []

    def publish_states(rows: Sequence[int], batch: FrameBatch, *_: Any) -> None:
        published.append((list(rows), copy.deepcopy(batch)))

    monkeypatch.setattr(shard._states, "publish_states", publish_states)
    rng = random.Random(3)
    for slot in shard.slots:
        shard.world.reset(slot.index, seed=slot.index)
        if slot.index % 3:  # the others idle, two thirds of them resting
            slot.state, slot.session = "teleop", f"S{slot.index}"
    for tick in range(ticks):
        shard.tick = tick
        driven = [slot for slot in shard.slots if slot.session is not None]
        commanded = rng.sample(driven, rng.randint(0, len(driven)))
        shard._apply_commands(
            {slot.robot_id: _payload(rng, slot, tick + 1) for slot in commanded}, 0.0
        )
        shard._step_and_publish(time.perf_counter())
    monkeypatch.undo()
    return published


def test_the_rest_stepping_with_the_last_group_changes_no_state_and_no_physics(
    redis_client: redis.Redis, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A small shard steps the robots without a state due with the last group that
    publishes; states, their order and the physics are those of separate groups."""
    results = []
    for number, state_group in ((8, 20), (9, 1)):
        shard = Shard(redis_client, shard=number, n_robots=6, episodes_dir=tmp_path / f"{number}")
        try:
            published = _run(shard, monkeypatch, state_group, ticks=150)
            results.append((published, shard.world.frame_batch(range(6))))
        finally:
            shard.close()
    (merged, merged_end), (apart, apart_end) = results
    assert [rows for rows, _ in merged] != [rows for rows, _ in apart]  # grouped otherwise
    assert [i for rows, _ in merged for i in rows] == [i for rows, _ in apart for i in rows]
    merged_arrays = [np.concatenate([b.qpos for _, b in merged]), merged_end.qpos]
    apart_arrays = [np.concatenate([b.qpos for _, b in apart]), apart_end.qpos]
    for got, expected in zip(merged_arrays, apart_arrays, strict=True):
        assert got.tobytes() == expected.tobytes()
    for name in ("t_s", "qvel", "ee_pos", "ee_quat", "gripper", "target_pos", "object_pos"):
        got = np.concatenate([getattr(b, name) for _, b in merged])
        expected = np.concatenate([getattr(b, name) for _, b in apart])
        assert got.tobytes() == expected.tobytes(), name


class _Socket:
    def __init__(self, messages: list[tuple[bytes, bytes]]) -> None:
        self.messages = messages

    def drain(self) -> Iterator[tuple[bytes, bytes]]:
        return iter(self.messages)


def test_drained_commands_are_the_latest_per_robot_with_or_without_the_channel_cache() -> None:
    robot_ids = {bus.robot_id(3, i): None for i in range(4)}
    rid = bus.robot_id(3, 1)
    messages = [
        (f"robot:{rid}:cmd".encode(), bus.pack({"seq": 1})),
        (f"robot:{rid}:cmd".encode(), bus.pack({"seq": 2})),
        (f"robot:{bus.robot_id(3, 2)}:ctl".encode(), b""),
        (f"robot:{bus.robot_id(3, 9)}:ctl".encode(), b""),  # not this shard's robot
        (f"robot:{bus.robot_id(3, 0)}:cmd".encode(), b"\xc1"),  # not msgpack
        (f"robot:{bus.robot_id(3, 3)}:cmd".encode(), bus.pack([1, 2])),  # not a map
        (f"robot:{rid}:x:cmd".encode(), bus.pack({"seq": 3})),  # an odd channel, as before
    ]
    channels: dict[bytes, tuple[str, bool]] = {}
    for cache in (None, channels, channels):
        hinted: set[str] = set()
        latest = bus_io.drain_commands(_Socket(messages), robot_ids, hinted, cache)
        assert latest == {rid: {"seq": 3}}
        assert hinted == {bus.robot_id(3, 2)}
    assert all(rid in robot_ids for rid, _ in channels.values())
