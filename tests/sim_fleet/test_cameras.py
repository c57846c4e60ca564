"""Opt-in cameras: recorded as Foxglove images, refused when out of range, held to a budget."""

from __future__ import annotations

import base64
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
import redis
from mcap.reader import make_reader
from PIL import Image

from sim_fleet import bus
from sim_fleet.shard import Shard


@pytest.fixture()
def shard(redis_client: redis.Redis, tmp_path: Path) -> Iterator[Shard]:
    instance = Shard(
        redis_client,
        shard=0,
        n_robots=4,
        episodes_dir=tmp_path / "episodes",
        render_budget_ms=50.0,
    )
    instance.start()
    yield instance
    instance.close()


def _control(client: redis.Redis, rid: str, kind: str, **body: Any) -> None:
    bus.send_control(client, rid, kind, **body)


def _episode_file(client: redis.Redis, shard: Shard, tmp_path: Path, rid: str) -> Path:
    _control(client, rid, "stop_episode", outcome="success")
    shard.step_once()
    shard._finisher.submit(lambda: None).result()
    for _, fields in client.xrange(bus.EVENTS_STREAM):
        kind, body = bus.decode_event(fields)
        if kind == "episode_finished" and body["robot_id"] == rid:
            return tmp_path / body["file_path"]
    raise AssertionError("no finished episode")


def _images(path: Path, topic: str) -> list[dict[str, Any]]:
    with open(path, "rb") as stream:
        return [
            orjson.loads(m.data) for _, _, m in make_reader(stream).iter_messages(topics=[topic])
        ]


def _start_all(client: redis.Redis, shard: Shard) -> None:
    for slot in shard.slots:
        _control(client, slot.robot_id, "assign", task="pick_place", session="S", seed=1)
        _control(client, slot.robot_id, "start_episode", session="S")
    shard.step_once()


def test_cameras_are_off_by_default_and_record_rgbd_when_enabled(
    shard: Shard, redis_client: redis.Redis, tmp_path: Path
) -> None:
    _control(
        redis_client,
        "s00-r001",
        "camera",
        cameras=["head_cam"],
        rate_hz=10,
        width=64,
        height=48,
        depth=True,
    )
    _start_all(redis_client, shard)
    for _ in range(round(1.0 / shard.period_s)):  # one second of sim time
        shard.step_once()
    plain = _episode_file(redis_client, shard, tmp_path, "s00-r000")
    with open(plain, "rb") as stream:
        topics = {c.topic for c in make_reader(stream).get_summary().channels.values()}
    assert not any(t.startswith("/camera") for t in topics), "cameras are opt-in"
    filmed = _episode_file(redis_client, shard, tmp_path, "s00-r001")
    colour = _images(filmed, "/camera/head_cam")
    assert 9 <= len(colour) <= 11, "10 Hz over one second"
    image = Image.open(io.BytesIO(base64.b64decode(colour[0]["data"])))
    assert colour[0]["format"] == "jpeg" and image.size == (64, 48)
    assert np.asarray(image).std() > 1.0, "the frame shows a scene, not a blank"
    depth = Image.open(
        io.BytesIO(base64.b64decode(_images(filmed, "/camera/head_cam/depth")[0]["data"]))
    )
    depth_mm = np.asarray(depth)
    assert depth.size == (64, 48) and 300 < np.median(depth_mm) < 3000, "table ~0.5–2 m away"


def test_out_of_range_camera_requests_are_refused_with_a_reason(
    shard: Shard, redis_client: redis.Redis
) -> None:
    _control(redis_client, "s00-r000", "camera", rate_hz=120)
    _control(redis_client, "s00-r000", "camera", cameras=["tail_cam"])
    shard.step_once()
    reasons = [bus.decode_event(f)[1]["reason"] for _, f in redis_client.xrange(bus.EVENTS_STREAM)]
    assert any("rate_hz" in r for r in reasons) and any("tail_cam" in r for r in reasons)
    assert shard.cameras.requests == {}


def test_the_render_budget_bounds_each_tick_and_serves_robots_in_turn(
    shard: Shard, redis_client: redis.Redis
) -> None:
    for slot in shard.slots:
        _control(redis_client, slot.robot_id, "camera", cameras=["head_cam"], rate_hz=1)
    shard.cameras.budget_ms = 0.5  # less than one frame: one robot per tick
    _start_all(redis_client, shard)  # the episodes start, and the first tick renders
    per_tick = [shard.cameras.frames_rendered]
    for _ in range(4):
        before = shard.cameras.frames_rendered
        for _ in range(shard.record_every):  # cameras render on frame ticks
            shard.step_once()
        per_tick.append(shard.cameras.frames_rendered - before)
    assert per_tick == [1, 1, 1, 1, 0], "one robot per tick, each in turn, then none is due"
    assert shard.cameras.frames_deferred >= 3
    assert all(shard.cameras.requests[i].next_due_s > 0.5 for i in range(4)), (
        "each robot got its turn"
    )
