"""A supervisor sees a robot's last fault on the robot page and in the fleet list.

Real API, Redis and fleet shard; Debian's Chromium through Playwright.
"""

from __future__ import annotations

import subprocess
import time

import httpx
import pytest
import redis
from playwright.sync_api import Browser, expect
from sqlalchemy.orm import Session

from sim_fleet import bus
from tests.factories import PASSWORD, bearer, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser


def test_the_robot_page_and_the_fleet_list_show_the_last_fault(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    fleet: subprocess.Popen[bytes],
    redis_client: redis.Redis,
    browser: Browser,
) -> None:
    supervisor = make_user(db, "supervisor", username="sue")
    token = token_for(db, supervisor)
    # A request the shard refuses: it reports a fault and the robot stays as it was.
    bus.send_control(redis_client, "s00-r000", "reset", task="juggle")
    deadline = time.monotonic() + 10
    while not (robot := http.get("/api/robots/s00-r000", headers=bearer(token)).json())[
        "last_fault"
    ]:
        assert time.monotonic() < deadline, "the fault was not recorded"
        time.sleep(0.1)
    assert "juggle" in robot["last_fault"]["reason"] and robot["state"] == "idle"

    page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
    page.goto(f"{api.url}/")
    page.fill("input[name=username]", supervisor.username)
    page.fill("input[name=password]", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_function("() => document.querySelector('#who')?.textContent")
    page.goto(f"{api.url}/robots/s00-r000")
    fault = page.locator("#robot-fault")
    expect(fault).to_contain_text("bad control request", timeout=10_000)
    expect(fault).to_contain_text("juggle")
    expect(fault.locator(".badge.fault")).to_be_visible()
    expect(page.locator("#robot-state")).to_have_text("idle")

    page.goto(f"{api.url}/robots")
    rows = page.locator("#robots tbody tr")
    expect(rows).to_have_count(2, timeout=10_000)
    expect(rows.filter(has_text="s00-r000")).to_contain_text("juggle")
    expect(rows.filter(has_text="s00-r001")).to_contain_text("none")
