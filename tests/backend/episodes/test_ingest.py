"""The fleet-event consumer: what it stores, and that no event is lost with a dead replica."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import redis
from sqlalchemy.orm import Session, sessionmaker

from backend.config import Settings
from backend.db import make_engine, make_session_factory
from backend.episodes.ingest import EventConsumer
from backend.episodes.models import Episode
from backend.fleet.models import Robot
from sim_fleet import bus
from sim_fleet.episode_reader import read_episode
from sim_fleet.shard import Shard


@pytest.fixture()
def session_factory(database_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(database_url)
    yield make_session_factory(engine)
    engine.dispose()


def _consumer(
    redis_client: redis.Redis, factory: sessionmaker[Session], settings: Settings, **kw: Any
) -> EventConsumer:
    return EventConsumer(redis_client, factory, settings.storage_dir, **kw)


def _wait(predicate: Callable[[], Any], timeout_s: float = 10.0, what: str = "") -> Any:
    deadline = time.monotonic() + timeout_s
    while not (value := predicate()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)
    return value


def _episode(factory: sessionmaker[Session], episode_id: str) -> Episode | None:
    with factory() as db:
        return db.get(Episode, episode_id)


def _robot(factory: sessionmaker[Session], robot_id: str) -> Robot | None:
    with factory() as db:
        return db.get(Robot, robot_id)


def test_the_registry_stores_the_seed_the_episode_file_was_recorded_with(
    redis_client: redis.Redis, session_factory: sessionmaker[Session], settings: Settings
) -> None:
    shard = Shard(redis_client, shard=0, n_robots=1, episodes_dir=settings.storage_dir / "episodes")
    consumer = _consumer(redis_client, session_factory, settings)
    shard.start()
    consumer.start()
    try:
        rid = "s00-r000"
        bus.send_control(redis_client, rid, "assign", task="pick_place", session="S", seed=4242)
        bus.send_control(redis_client, rid, "start_episode", session="S", episode_id="seeded")
        for _ in range(3):
            shard.step_once()
        started = _wait(lambda: _episode(session_factory, "seeded"), what="episode_started")
        assert started.status == "recording" and started.seed == 4242
        bus.send_control(redis_client, rid, "stop_episode", outcome="success")
        for _ in range(3):
            shard.step_once()
        shard._finisher.submit(lambda: None).result()
        finished = _wait(
            lambda: (e := _episode(session_factory, "seeded")) and e.status != "recording" and e,
            what="episode_finished",
        )
    finally:
        consumer.stop()
        shard.close()
    assert finished.status == "finished" and finished.seed == 4242
    recorded = read_episode(settings.storage_dir / str(finished.file_path))
    assert int(recorded.metadata["seed"]) == finished.seed


def test_an_event_a_dead_replica_read_is_claimed_and_applied_by_a_live_one(
    redis_client: redis.Redis, session_factory: sessionmaker[Session], settings: Settings
) -> None:
    redis_client.xgroup_create(bus.EVENTS_STREAM, bus.EVENTS_GROUP, id="0", mkstream=True)
    redis_client.xadd(
        bus.EVENTS_STREAM,
        bus.encode_event(  # type: ignore[arg-type]
            "episode_started",
            episode_id="orphan",
            robot_id="s00-r000",
            task="pick_place",
            seed=9,
            started_at=time.time(),
        ),
    )
    # Another replica reads the event and dies before it applies and acknowledges it...
    taken = redis_client.xreadgroup(bus.EVENTS_GROUP, "dead-replica", {bus.EVENTS_STREAM: ">"})
    assert taken and len(taken[0][1]) == 1
    # ...just as this one starts: the event is not yet idle long enough to be claimed.
    live = _consumer(redis_client, session_factory, settings, claim_idle_ms=400)
    live.start()
    try:
        episode = _wait(lambda: _episode(session_factory, "orphan"), what="the claimed event")
        _wait(
            lambda: redis_client.xpending(bus.EVENTS_STREAM, bus.EVENTS_GROUP)["pending"] == 0,
            what="the claimed event's acknowledgement",
        )
    finally:
        live.stop()
    assert episode.seed == 9


def test_a_fault_is_kept_on_its_robot_and_a_faulted_robot_is_reset_to_idle(
    redis_client: redis.Redis,
    session_factory: sessionmaker[Session],
    settings: Settings,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    shard = Shard(redis_client, shard=0, n_robots=1, episodes_dir=settings.storage_dir / "episodes")
    consumer = _consumer(redis_client, session_factory, settings)
    shard.start()
    consumer.start()
    rid = "s00-r000"
    try:
        # The physics reset fails once, while the robot is being assigned.
        reset = shard.world.reset

        def failing_reset(*args: Any, **kwargs: Any) -> Any:
            monkeypatch.setattr(shard.world, "reset", reset)
            raise RuntimeError("layout failed")

        monkeypatch.setattr(shard.world, "reset", failing_reset)
        bus.send_control(redis_client, rid, "assign", task="pick_place", session="S", seed=1)
        shard.step_once()
        assert shard.by_id[rid].state == "fault"
        robot = _wait(
            lambda: (r := _robot(session_factory, rid)) and r.last_fault_at and r,
            what="the fault on the robot",
        )
        assert robot.last_fault_reason == "control request failed: layout failed"
        # The consumer sent the robot a reset; the shard applies it on its next ticks.
        deadline = time.monotonic() + 5.0
        while shard.by_id[rid].state != "idle":
            assert time.monotonic() < deadline, "the faulted robot was not reset"
            shard.step_once()
            time.sleep(0.01)
    finally:
        consumer.stop()
        shard.close()
    assert shard.by_id[rid].session == "S", "the tutor keeps the robot"
    requests = [bus.decode_control(f)[0] for _, f in redis_client.xrange(bus.control_stream(rid))]
    assert requests == ["assign", "reset"]


def test_a_robot_whose_reset_failed_is_not_reset_again_and_again(
    redis_client: redis.Redis, session_factory: sessionmaker[Session], settings: Settings
) -> None:
    rid = "s00-r000"
    redis_client.hset(bus.ROBOTS_KEY, rid, bus.encode_registry_entry(0, "fault", None))
    fault = {"robot_id": rid, "reason": "control request failed: x", "request": "reset"}
    redis_client.xadd(bus.EVENTS_STREAM, bus.encode_event("fault", **fault))  # type: ignore[arg-type]
    consumer = _consumer(redis_client, session_factory, settings)
    consumer.start()
    try:
        _wait(lambda: (r := _robot(session_factory, rid)) and r.last_fault_at, what="the fault")
    finally:
        consumer.stop()
    assert redis_client.xlen(bus.control_stream(rid)) == 0


@pytest.mark.parametrize("duration_s", [0.0, 2.5], ids=["no frame", "frames"])
def test_an_episode_recovered_without_its_start_registered_is_ended_not_recording(
    session_factory: sessionmaker[Session], settings: Settings, duration_s: float
) -> None:
    """The shard died before its start event was read, or before a frame reached the file."""
    from backend.episodes.ingest import apply_event

    body = {
        "episode_id": "empty-partial",
        "file_path": "episodes/empty-partial.mcap",
        "bytes": 0,
        "sha256": "0" * 64,
        "frame_count": int(duration_s * 10),
        "duration_s": duration_s,
        "metadata": {"robot": "s00-r000", "task": "pick_place"},
    }
    with session_factory() as db:
        apply_event(db, settings.storage_dir, "episode_recovered", body)
        db.commit()
    episode = _episode(session_factory, "empty-partial")
    assert episode is not None and episode.status == "recovered"
    assert episode.ended_at is not None
    assert (episode.ended_at - episode.started_at).total_seconds() == pytest.approx(duration_s)
