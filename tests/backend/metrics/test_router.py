"""``GET /metrics`` over HTTP: the text parses, counts follow requests, gauges match the API."""

from __future__ import annotations

import time
import uuid

import httpx
import orjson
import pytest
import redis
from prometheus_client.parser import text_string_to_metric_families
from prometheus_client.samples import Sample
from sqlalchemy.orm import Session

from backend.jobs.models import Job
from backend.queue.models import QueueEntry
from sim_fleet import bus
from tests.factories import bearer, make_episode, make_user, token_for

HISTOGRAM = "dfactory_http_request_duration_seconds"


@pytest.fixture()
def admin(db: Session) -> dict[str, str]:
    return bearer(token_for(db, make_user(db, "admin")))


def scrape(http: httpx.Client, headers: dict[str, str]) -> list[Sample]:
    """Every sample of one scrape, parsed by prometheus-client's own parser."""
    res = http.get("/metrics", headers=headers)
    assert res.status_code == 200, res.text
    assert res.headers["content-type"].startswith("text/plain")
    return [s for family in text_string_to_metric_families(res.text) for s in family.samples]


def value(samples: list[Sample], name: str, **labels: str) -> float:
    """The one sample named ``name`` whose labels include ``labels`` (0 when none)."""
    found = [s for s in samples if s.name == name and labels.items() <= s.labels.items()]
    assert len(found) <= 1, f"{name}{labels} matches {len(found)} samples"
    return found[0].value if found else 0.0


def test_request_histogram_counts_requests_by_route_template(
    http: httpx.Client, admin: dict[str, str]
) -> None:
    tasks = {"route": "/api/tasks", "method": "GET", "status": "2xx"}
    episode = {"route": "/api/episodes/{episode_id}", "method": "GET", "status": "4xx"}
    before = scrape(http, admin)
    for _ in range(3):
        assert http.get("/api/tasks", headers=admin).status_code == 200
    for missing in ("nope-1", "nope-2"):
        assert http.get(f"/api/episodes/{missing}", headers=admin).status_code == 404
    assert http.get("/no/such/page").status_code == 404
    after = scrape(http, admin)

    count = f"{HISTOGRAM}_count"
    assert value(after, count, **tasks) - value(before, count, **tasks) == 3
    # Raw paths never become labels: two ids, one series.
    assert value(after, count, **episode) - value(before, count, **episode) == 2
    assert not any("nope" in s.labels.get("route", "") for s in after)
    assert value(after, count, route="<unmatched>", method="GET", status="4xx") >= 1
    # Every request falls in the +Inf bucket and took some time.
    assert value(after, f"{HISTOGRAM}_bucket", le="+Inf", **tasks) == value(after, count, **tasks)
    assert value(after, f"{HISTOGRAM}_sum", **tasks) > 0
    # The scrape leaves itself out; the API process reports its own CPU.
    assert not any(s.labels.get("route") == "/metrics" for s in after)
    assert value(after, "process_cpu_seconds_total") > 0


def test_database_gauges_match_what_the_api_lists(
    http: httpx.Client, db: Session, admin: dict[str, str]
) -> None:
    tutor = make_user(db, "tutor")
    for _ in range(2):
        make_episode(db, tutor_id=tutor.id, duration_s=30.0)
    make_episode(db, mode="policy", status="recording", outcome=None)
    db.add_all(
        [
            Job(id=uuid.uuid4().hex, kind="velocity_normalization", status="queued", params={}),
            Job(id=uuid.uuid4().hex, kind="velocity_normalization", status="failed", params={}),
            Job(id=uuid.uuid4().hex, kind="train", status="queued", params={}),
        ]
    )
    db.add(QueueEntry(user_id=make_user(db, "tutor").id, tasks=[], status="waiting"))
    db.commit()
    samples = scrape(http, admin)

    for kind, state in [
        ("velocity_normalization", "queued"),
        ("velocity_normalization", "failed"),
        ("train", "queued"),
        ("train", "succeeded"),
    ]:
        listed = http.get("/api/jobs", params={"kind": kind, "status": state}, headers=admin)
        assert value(samples, "dfactory_jobs", kind=kind, state=state) == listed.json()["total"]
    assert value(samples, "dfactory_jobs", kind="train", state="queued") == 1

    for mode, status in [("teleop", "finished"), ("policy", "recording"), ("teleop", "failed")]:
        listed = http.get("/api/episodes", params={"mode": mode, "status": status}, headers=admin)
        assert (
            value(samples, "dfactory_episodes", mode=mode, status=status) == listed.json()["total"]
        )
    recorded = value(
        samples, "dfactory_episodes_recorded_seconds", mode="teleop", status="finished"
    )
    assert recorded == pytest.approx(60.0, abs=0.01)

    waiting = http.get("/api/queue", headers=admin).json()["waiting"]
    assert value(samples, "dfactory_queue_waiting_tutors") == len(waiting) == 1
    assert value(samples, "dfactory_queue_oldest_wait_seconds") >= 0
    assert value(samples, "dfactory_metrics_source_up", source="database") == 1


def test_a_stored_label_counts_in_total_and_in_the_last_minute(
    http: httpx.Client, db: Session, admin: dict[str, str]
) -> None:
    episode = make_episode(db)
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    before = scrape(http, admin)
    res = http.post(
        f"/api/episodes/{episode.id}/labels/thumbs",
        json={"events": [{"t_s": 1.0, "up": True}]},
        headers=labeler,
    )
    assert res.status_code in (200, 201), res.text
    after = scrape(http, admin)
    stored = "dfactory_labels_stored_total"
    assert value(after, stored, kind="thumbs") - value(before, stored, kind="thumbs") == 1
    assert value(after, "dfactory_labels_last_minute", kind="thumbs") == 1
    assert value(after, "dfactory_labels_last_minute", kind="mcq") == 0


def test_fleet_series_follow_the_registry_and_the_shards(
    http: httpx.Client, redis_client: redis.Redis, admin: dict[str, str]
) -> None:
    now = time.time()
    redis_client.hset(
        bus.ROBOTS_KEY,
        mapping={
            "s00-r000": bus.encode_registry_entry(0, "teleop", "pick_place"),
            "s00-r001": bus.encode_registry_entry(0, "idle", None),
            "s00-r002": bus.encode_registry_entry(0, "idle", None),
        },
    )
    status = {
        "shard": 0,
        "heartbeat_at": now,
        "robots": 3,
        "driven": 1,
        "ticks": 12345,
        "real_time_factor": 0.87,
        "tick_p50_ms": 2.5,
        "tick_p99_ms": 8.0,
        "late_p50_ms": 0.1,
        "late_p99_ms": 1.2,
        "command_age_p50_ms": 4.0,
        "command_age_p99_ms": 9.5,
        "phase_physics_ms": 1.5,
    }
    stale = {"shard": 1, "heartbeat_at": now - 600, "robots": 2, "tick_p50_ms": 99.0}
    redis_client.hset(bus.SHARDS_KEY, mapping={"0": orjson.dumps(status), "1": orjson.dumps(stale)})
    samples = scrape(http, admin)

    robots = http.get("/api/robots", headers=admin).json()["items"]
    for state in ("teleop", "idle"):
        listed = sum(r["state"] == state for r in robots)
        assert value(samples, "dfactory_robots", state=state) == listed
    assert value(samples, "dfactory_robots", state="idle") == 2

    assert value(samples, "dfactory_shard_up", shard="0") == 1
    assert value(samples, "dfactory_shard_up", shard="1") == 0
    assert value(samples, "dfactory_shard_ticks_total", shard="0") == 12345
    assert value(samples, "dfactory_shard_real_time_factor", shard="0") == pytest.approx(0.87)
    tick = "dfactory_shard_tick_duration_seconds"
    assert value(samples, tick, shard="0", quantile="0.99") == pytest.approx(0.008)
    lateness = "dfactory_shard_tick_lateness_seconds"
    assert value(samples, lateness, shard="0", quantile="0.5") == pytest.approx(0.0001)
    apply = "dfactory_teleop_command_apply_delay_seconds"
    assert value(samples, apply, shard="0", quantile="0.5") == pytest.approx(0.004)
    phase = "dfactory_shard_phase_seconds"
    assert value(samples, phase, shard="0", phase="physics") == pytest.approx(0.0015)
    # A dead shard's last timings are not reported as current.
    assert not any(s.name == tick and s.labels.get("shard") == "1" for s in samples)
    assert value(samples, "dfactory_metrics_source_up", source="redis") == 1


def test_only_admins_scrape(http: httpx.Client, db: Session) -> None:
    assert http.get("/metrics").status_code == 401
    for role in ("tutor", "labeler", "supervisor"):
        res = http.get("/metrics", headers=bearer(token_for(db, make_user(db, role))))
        assert res.status_code == 403, role
        assert res.json()["error"]["code"] == "forbidden"
