"""The /admin dashboard in Chromium: the numbers on the page are the API's, the charts are
drawn, robots come and go live, and a tutor is shown nothing."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx
import orjson
import pytest
import redis
from playwright.sync_api import Browser, expect
from sqlalchemy.orm import Session

from sim_fleet import bus
from tests.backend.admin.factory import ROBOTS, build_floor, publish_robots
from tests.browser.helpers import log_in
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser


@contextmanager
def beating(client: redis.Redis) -> Iterator[None]:
    """The factory's robots keep beating, as live shards do, so none of them goes offline
    (after the heartbeat timeout) while a slow machine logs in and loads the page."""
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(0.5):
            publish_robots(client)
            publish_shards(client)

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def publish_shards(client: redis.Redis) -> None:
    """Two shards' heartbeats: shard 0 keeps real time, shard 1 has fallen behind."""
    base = {"heartbeat_at": time.time(), "robots": 2, "ticks": 100, "tick_p50_ms": 2.0}
    statuses = {
        "0": {**base, "shard": 0, "driven": 1, "real_time_factor": 1.0},
        "1": {**base, "shard": 1, "driven": 2, "real_time_factor": 0.62},
    }
    client.hset(bus.SHARDS_KEY, mapping={k: orjson.dumps(v) for k, v in statuses.items()})


def test_the_dashboard_shows_the_apis_numbers_and_draws_its_charts(
    api: ApiServer, http: httpx.Client, db: Session, redis_client: redis.Redis, browser: Browser
) -> None:
    floor = build_floor(db, redis_client)
    make_user(db, "admin", username="ada")
    token = bearer(token_for(db, make_user(db, "admin")))
    overview = http.get("/api/admin/overview", headers=token).json()

    with beating(redis_client):
        page = log_in(browser, api, "ada")
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(f"{api.url}/admin")
        expect(page.locator("#fleet-grid .robot")).to_have_count(len(ROBOTS))
        for state, n in overview["fleet"]["by_state"].items():
            expect(page.locator(f"#fleet-states li[data-state='{state}'] b")).to_have_text(str(n))
            expect(page.locator(f"#fleet-grid .robot[data-state='{state}']")).to_have_count(n)
        expect(page.locator("#stat-online")).to_have_text(str(overview["fleet"]["online"]))
        expect(page.locator("#stat-waiting")).to_have_text(str(overview["queue"]["waiting"]))
        jobs = overview["jobs"]
        expect(page.locator("#stat-jobs")).to_have_text(f"{jobs['running']} · {jobs['queued']}")
        expect(page.locator("#stat-failed")).to_have_text(str(jobs["failed_24h"]))
        expect(page.locator("#jobs tbody tr")).to_have_count(len(jobs["active"]))
        running = page.locator("#jobs tbody tr").first.locator("progress")
        assert running.evaluate("p => p.value") == pytest.approx(0.4)
        expect(page.locator(f"#failures li[data-job='{floor.failed_job_id}']")).to_contain_text(
            "boom"
        )
        labeling = overview["labeling"]
        expect(page.locator("#stat-coverage")).to_have_text(
            f"{labeling['labeled']} / {labeling['episodes']} (20%)"
        )
        pick = page.locator("#labeling tr[data-task='pick_place'] td")
        expect(pick.nth(1)).to_have_text("3")
        expect(page.locator("#health li[data-component='workers']")).to_be_visible()
        # Each shard's pace against real time; the one behind is flagged.
        shards = page.locator("#shards tbody tr")
        expect(shards).to_have_count(2)
        expect(shards.nth(0).locator("td").nth(5)).to_have_text("1.00×")
        behind = shards.nth(1).locator("td").nth(5).locator("span")
        expect(behind).to_have_text("0.62×")
        expect(behind).to_have_class("failing")

        # All three charts draw a canvas; the episodes chart has a line per task and mode.
        for chart in ("hours", "episodes", "success"):
            expect(page.locator(f"#chart-{chart} canvas")).to_have_count(1)
        series = page.evaluate("() => window.adminDashboard.charts.episodes.series")
        assert series == ["handover · policy", "pick place · teleop"]
        shown = page.evaluate(
            "() => window.adminDashboard.throughput.episodes.reduce((a, b) => a + b)"
        )
        assert shown == 6

    # Live: a robot that stops beating goes offline on the page without a reload.
    redis_client.hdel(bus.ROBOTS_KEY, "s00-r002", "s00-r003")
    expect(page.locator("#fleet-grid .robot[data-robot='s00-r002']")).to_have_count(0)
    expect(page.locator("#stat-robots")).to_have_text("2")
    assert errors == []


def test_a_tutor_is_told_the_dashboard_is_for_admins(
    api: ApiServer, db: Session, browser: Browser
) -> None:
    make_user(db, "tutor", username="tom")
    page = log_in(browser, api, "tom")
    page.goto(f"{api.url}/admin")
    expect(page.locator("#refused")).to_contain_text("for admins")
    expect(page.locator("#dashboard")).to_be_hidden()
    expect(page.locator("#nav a[href='/admin']")).to_have_count(0)
