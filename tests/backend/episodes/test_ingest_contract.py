"""The API's event consumer drops a malformed fleet event and goes on with the next."""

from __future__ import annotations

import subprocess
import time

import httpx
import orjson
import redis
from sqlalchemy.orm import Session

from backend.episodes.ingest import DEAD_LETTER_STREAM
from sim_fleet import bus
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


def test_a_malformed_event_is_dropped_and_the_fleets_next_events_are_registered(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    fleet: subprocess.Popen[bytes],
    redis_client: redis.Redis,
) -> None:
    token = token_for(db, make_user(db, "admin"))
    rid = "s00-r000"
    # Written by hand: `bus.encode_event` would refuse it. Before the contract, this entry
    # raised in the consumer and was retried forever, holding up every event behind it.
    redis_client.xadd(
        bus.EVENTS_STREAM,
        {"kind": "episode_finished", "body": orjson.dumps({"robot_id": rid, "bytes": "many"})},
    )
    bus.send_control(redis_client, rid, "assign", task="pick_place", session="S", seed=5)
    bus.send_control(redis_client, rid, "start_episode", session="S", episode_id="after-bad")
    time.sleep(0.5)
    bus.send_control(redis_client, rid, "stop_episode", outcome="success")
    deadline = time.monotonic() + 20
    while True:
        res = http.get("/api/episodes/after-bad", headers=bearer(token))
        if res.status_code == 200 and res.json()["status"] == "finished":
            break
        assert time.monotonic() < deadline, f"the next episode was not registered: {res.text}"
        time.sleep(0.1)
    assert res.json()["outcome"] == "success" and res.json()["seed"] == 5
    pending = redis_client.xpending(bus.EVENTS_STREAM, bus.EVENTS_GROUP)
    assert pending["pending"] == 0, "the malformed entry is acknowledged, not redelivered"
    assert fleet.poll() is None


def test_an_event_the_database_refuses_goes_to_the_dead_letters_and_the_next_is_registered(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    redis_client: redis.Redis,
) -> None:
    token = token_for(db, make_user(db, "admin"))
    refused = bus.encode_event(
        "episode_started",
        episode_id="no-such-tutor",
        robot_id="s00-r001",
        task="pick_place",
        seed=1,
        started_at=time.time(),
        tutor_id=2_000_000_000,  # no such user: the foreign key refuses it, every time
    )
    redis_client.xadd(bus.EVENTS_STREAM, refused)
    redis_client.xadd(
        bus.EVENTS_STREAM,
        bus.encode_event(
            "episode_started",
            episode_id="behind-it",
            robot_id="s00-r002",
            task="pick_place",
            seed=2,
            started_at=time.time(),
        ),
    )
    deadline = time.monotonic() + 30
    while http.get("/api/episodes/behind-it", headers=bearer(token)).status_code != 200:
        assert time.monotonic() < deadline, "the event behind the refused one was held up"
        time.sleep(0.2)
    assert http.get("/api/episodes/no-such-tutor", headers=bearer(token)).status_code == 404
    dead = redis_client.xrange(DEAD_LETTER_STREAM)
    assert len(dead) == 1
    fields = dead[0][1]
    assert b"no-such-tutor" in fields[b"body"] and b"FOREIGN KEY" in fields[b"error"].upper()
    pending = redis_client.xpending(bus.EVENTS_STREAM, bus.EVENTS_GROUP)
    assert pending["pending"] == 0
