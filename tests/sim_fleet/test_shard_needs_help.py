"""Needs-help alarms from a real shard on a real Redis: a policy robot that stalls raises
``needs_help`` on ``fleet:events`` once per episode; a tutor's robot never does."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis

from sim_fleet import bus
from sim_fleet.shard import Shard
from sim_fleet.tasks.needs_help import HelpConfig

POLICY, TUTOR = "s00-r000", "s00-r001"
_SEQ = itertools.count(1)


@pytest.fixture()
def shard(redis_client: redis.Redis, tmp_path: Path) -> Iterator[Shard]:
    instance = Shard(redis_client, shard=0, n_robots=2, episodes_dir=tmp_path / "episodes")
    instance.start()
    yield instance
    instance.close()


def _events(client: redis.Redis, kind: str) -> list[dict[str, Any]]:
    decoded = [bus.decode_event(fields) for _, fields in client.xrange(bus.EVENTS_STREAM)]
    return [body for k, body in decoded if k == kind]


def _hold_still(
    client: redis.Redis, shard: Shard, seconds: float, uncertainty: float | None = None
) -> None:
    """Both robots' drivers keep sending their current targets (the arms stand still),
    ten commands per simulated second, as a stalled policy would."""
    for tick in range(round(seconds / shard.period_s)):
        if tick % 10 == 0:
            seq = next(_SEQ)
            for index, (rid, session) in enumerate([(POLICY, "D1"), (TUTOR, "S1")]):
                target = shard.world.frame(index).target_pos
                body: dict[str, Any] = {"seq": seq, "session": session, "kind": "target"}
                body["pos"] = target.tolist()
                if uncertainty is not None:
                    body["uncertainty"] = uncertainty
                client.publish(bus.cmd_channel(rid), bus.pack(body))
            time.sleep(0.003)  # let the commands land before the tick
        shard.step_once()


def _deploy_and_assign(client: redis.Redis, shard: Shard) -> None:
    bus.send_control(
        client, POLICY, "load_policy", session="D1", policy_id="p-1", version="1", task="pick_place"
    )
    bus.send_control(client, TUTOR, "assign", task="pick_place", session="S1", tutor_id=7)
    bus.send_control(client, TUTOR, "start_episode", session="S1")
    for _ in range(2):
        shard.step_once()
        time.sleep(0.01)


def test_a_stalled_policy_robot_raises_one_needs_help_and_a_tutors_robot_none(
    shard: Shard, redis_client: redis.Redis
) -> None:
    _deploy_and_assign(redis_client, shard)
    _hold_still(redis_client, shard, 2.0)
    assert shard.by_id[POLICY].state == "policy"
    assert _events(redis_client, "needs_help") == [], "still for 2 s is not yet stuck"

    _hold_still(redis_client, shard, 3.0)
    alarms = _events(redis_client, "needs_help")
    started = [e for e in _events(redis_client, "episode_started") if e["robot_id"] == POLICY]
    assert len(alarms) == 1, "one alarm per episode, from the policy robot only"
    alarm = alarms[0]
    assert alarm["robot_id"] == POLICY and alarm["episode_id"] == started[-1]["episode_id"]
    assert alarm["task"] == "pick_place" and alarm["reason"] == "arms_stuck"
    assert "not moved" in alarm["detail"] and 0 < alarm["urgency"] <= 1
    assert HelpConfig().still_s <= alarm["t_s"] <= HelpConfig().still_s + 0.5
    assert abs(alarm["at"] - time.time()) < 60


def test_the_policy_runners_uncertainty_raises_policy_unsure(
    shard: Shard, redis_client: redis.Redis
) -> None:
    shard.help_config = HelpConfig(reasons=("policy_unsure",), uncertainty_threshold=0.5)
    _deploy_and_assign(redis_client, shard)
    _hold_still(redis_client, shard, 0.5, uncertainty=0.2)
    _hold_still(redis_client, shard, 1.5, uncertainty=0.8)
    alarms = _events(redis_client, "needs_help")
    assert [(a["robot_id"], a["reason"]) for a in alarms] == [(POLICY, "policy_unsure")]
    assert "uncertainty 0.800 above 0.500" in alarms[0]["detail"]
