"""The /supervise page: a supervisor takes a policy robot over from its alert with the
keyboard, drives it, hands it back, takes it over again and ends its episode; the
interventions are in the registry and the episode file."""

from __future__ import annotations

import subprocess
from collections.abc import Callable

import httpx
import pytest
import redis
from playwright.sync_api import Browser, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from sim_fleet.episode_reader import read_episode
from tests.backend.supervision.test_takeover import _raise_alarm
from tests.browser.helpers import log_in
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.sim_fleet.pilot import test_pilot
from tests.sim_fleet.pilot.test_pilot import _expert_policy, _file_path, _robots, _wait

pytestmark = pytest.mark.browser
start_pilot = test_pilot.start_pilot  # the fixture, shared with the runner's tests


def test_a_supervisor_takes_over_from_an_alert_drives_and_hands_back(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    settings: Settings,
    redis_client: redis.Redis,
    fleet: subprocess.Popen[bytes],
    start_pilot: Callable[[], subprocess.Popen[bytes]],
    browser: Browser,
) -> None:
    make_user(db, "supervisor", username="sue")
    other = bearer(token_for(db, make_user(db, "supervisor")))
    policy_id = _expert_policy(settings)
    res = http.post(f"/api/policies/{policy_id}/deploy", json={"count": 2}, headers=other)
    assert res.status_code == 200, res.text
    start_pilot()
    robot = sorted(_robots(redis_client))[0]
    _wait("the runner driving", lambda: _robots(redis_client)[robot].state == "policy", 60)
    episode_id = _robots(redis_client)[robot].extra["episode_id"]
    _raise_alarm(redis_client, robot, episode_id, reason="arms_stuck", urgency=0.8)

    page = log_in(browser, api, "sue")
    page.goto(f"{api.url}/supervise")
    expect(page.locator("#tiles .tile")).to_have_count(2)
    expect(page.locator(f".tile[data-robot='{robot}']")).to_have_class("tile alerted")
    expect(page.locator("#alerts li")).to_have_count(1)
    expect(page.locator("#alerts li").first).to_contain_text("arms stuck")

    # One key takes the most urgent alert's robot over.
    page.keyboard.press("t")
    expect(page.locator("#drive")).to_be_visible()
    expect(page.locator("#drive-robot")).to_have_text(robot)
    expect(page.locator("#alerts li")).to_have_count(0)
    # Another supervisor is refused the robot.
    refused = http.post(f"/api/robots/{robot}/takeover", json={}, headers=other)
    assert refused.status_code == 409, refused.text

    # The teleop keys drive it: E raises the left gripper.
    page.wait_for_function(
        "() => window.supervise.status && window.supervise.status.state"
        " && window.supervise.status.state.state === 'teleop'"
    )
    z0 = page.evaluate("() => window.supervise.status.state.target_pos[2]")
    page.keyboard.down("e")
    page.wait_for_function(
        f"() => window.supervise.status.state.target_pos[2] > {z0} + 0.02", timeout=10_000
    )
    page.keyboard.up("e")
    assert page.evaluate("() => window.supervise.status.sent") > 0

    # B hands it back: the policy drives on.
    page.keyboard.press("b")
    expect(page.locator("#drive")).to_be_hidden()
    _wait("the policy driving again", lambda: _robots(redis_client)[robot].state == "policy", 30)

    # Taken over again with a click on its tile, and X ends the episode as a failure.
    page.locator(f".tile[data-robot='{robot}']").click()
    expect(page.locator("#drive")).to_be_visible()
    ended_episode = _robots(redis_client)[robot].extra["episode_id"]
    page.keyboard.press("x")
    expect(page.locator("#drive")).to_be_hidden()

    def registered() -> dict | None:
        body = http.get(f"/api/episodes/{ended_episode}", headers=other).json()
        return body if body.get("status") == "failed" else None

    episode = _wait("the ended episode registered", registered, 30)
    assert episode["mode"] == "supervised"
    data = read_episode(settings.storage_dir / _file_path(db, ended_episode))
    assert [e.data["phase"] for e in data.events_of("intervention")][-2:] == ["start", "end"]
    assert data.intervention.any()
    rows = http.get("/api/interventions", params={"robot_id": robot}, headers=other).json()
    assert [r["action"] for r in rows["items"]] == ["end", "resume"]
