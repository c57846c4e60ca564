"""A tutor teleoperates from the browser: log in, queue, drive with keys, finish, see it listed.

Real API, Redis, fleet shard and viewer process; Debian's Chromium through Playwright.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from tests.backend.viewer.hand import ViewerHand
from tests.factories import PASSWORD, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser
VIEWPORT = {"width": 1366, "height": 768}  # the most common laptop screen


def _log_in(browser: Browser, api: ApiServer, username: str) -> Page:
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.goto(f"{api.url}/")
    page.fill("input[name=username]", username)
    page.fill("input[name=password]", PASSWORD)
    page.click("button[type=submit]")
    return page


def _ee_pos(page: Page) -> np.ndarray:
    return np.array(page.evaluate("window.teleop.state.ee_pos"))


def _wait_state(page: Page, predicate: str, timeout_s: float = 10.0) -> None:
    page.wait_for_function(
        f"() => window.teleop && window.teleop.state && ({predicate})", timeout=timeout_s * 1000
    )


def test_tutor_drives_with_keys_finishes_and_sees_the_episode(
    api: ApiServer,
    db: Session,
    fleet: subprocess.Popen[bytes],
    viewer: str,
    browser: Browser,
    artifacts: Path,
) -> None:
    tutor = make_user(db, "tutor", username="ada")
    make_user(db, "tutor", username="bob")
    make_user(db, "supervisor", username="sue")

    page = _log_in(browser, api, tutor.username)
    page.wait_for_url("**/tutor")
    page.click("#btn-join")
    expect(page.locator("#robot-name")).to_have_text("s00-r000", timeout=10_000)
    page.click("#open-teleop")
    page.wait_for_url("**/teleop")
    _wait_state(page, "window.teleop.robotId === 's00-r000'")
    # The 3D view connects through the API to the viewer and shows this robot, driving.
    view = page.frame_locator("#viewer")
    expect(view.get_by_text("s00-r000")).to_be_visible(timeout=20_000)
    expect(view.get_by_text("driving")).to_be_visible()

    page.keyboard.press("Enter")
    _wait_state(page, "window.teleop.recording")
    start = _ee_pos(page)
    page.keyboard.down("KeyW")  # left gripper forward
    page.keyboard.down("KeyE")  # and up
    page.wait_for_timeout(1200)
    page.keyboard.up("KeyW")
    page.keyboard.up("KeyE")
    _wait_state(page, "window.teleop.latency !== null")
    page.wait_for_timeout(400)
    moved = _ee_pos(page) - start
    assert moved[0] > 0.05 and moved[2] > 0.05, f"left gripper moved {moved[:3]}"
    assert np.linalg.norm(moved[3:]) < 0.01, "the right arm stayed"
    expect(page.locator("#hud-hold")).to_be_visible()  # no input: the deadman holds
    latency = page.evaluate("window.teleop.latency")
    assert 0 < latency < 500
    expect(page.locator("#latency")).to_have_text(f"{round(latency)} ms", timeout=2000)
    # Dragging the right gripper's gizmo in the 3D view moves the right gripper one to one.
    view_url = api.url.replace("http://", "ws://") + "/viewer/s00-r000"
    hand = ViewerHand(view_url, token_for(db, tutor))
    try:
        before = _ee_pos(page)
        right = tuple(page.evaluate("window.teleop.state.target_pos")[3:])
        wxyz = tuple(page.evaluate("window.teleop.state.target_quat")[4:])
        goal = (right[0], right[1] + 0.06, right[2])
        hand.drag("/target/right", right, goal, wxyz, seconds=1.0)
        page.wait_for_timeout(600)
        dragged = _ee_pos(page) - before
        assert dragged[4] > 0.04 and abs(dragged[3]) < 0.02, f"right gripper moved {dragged[3:]}"
    finally:
        hand.close()

    # Headless Chromium renders in software; viser says so in a notice we close for the shot.
    notice = view.locator(".mantine-Notification-root button")
    if notice.count():
        notice.first.click()
        page.wait_for_timeout(500)
    page.screenshot(path=str(artifacts / "teleop.png"))

    page.keyboard.press("KeyN")
    page.wait_for_timeout(200)
    # Nothing reached the tote, so the page asks before it records a success.
    page.once("dialog", lambda dialog: dialog.accept())
    page.keyboard.press("KeyY")
    _wait_state(page, "!window.teleop.recording && window.teleop.state.state === 'idle'")

    page.goto(f"{api.url}/tutor")
    # The row exists from the start of the episode; it shows the outcome once registered.
    row = page.locator("#episodes tbody tr[data-episode]").first
    deadline = time.monotonic() + 15
    while "success" not in (row.text_content() or "") and time.monotonic() < deadline:
        page.wait_for_timeout(300)
        page.reload()
        row.wait_for()
    expect(row).to_contain_text("success")
    expect(row).to_contain_text("s00-r000")
    expect(row.locator("td").nth(5)).to_have_text("1")  # the subtask marker
    page.screenshot(path=str(artifacts / "tutor.png"))

    # Another tutor has no robot: the page sends nothing and the socket refuses commands.
    other = _log_in(browser, api, "bob")
    other.wait_for_url("**/tutor")
    other.goto(f"{api.url}/teleop")
    expect(other.locator("#no-robot")).to_be_visible()
    other.wait_for_function("() => window.teleop && window.teleop.socketOpen")
    other.evaluate(
        "window.teleop.send({type: 'command', seq: 1, t_client: Date.now(), "
        "kind: 'delta', dpos: [[0.1, 0, 0], [0, 0, 0]]})"
    )
    expect(other.locator("#toast")).to_contain_text("no robot is assigned")
    refused = other.goto(f"{api.url}/viewer/s00-r000/")
    assert refused is not None and refused.status == 403

    # A supervisor watches the robot read-only.
    sup = _log_in(browser, api, "sue")
    sup.wait_for_url("**/robots")
    sup.click("a[href='/robots/s00-r000']")
    sup.wait_for_url("**/robots/s00-r000")
    expect(sup.frame_locator("#viewer").get_by_text("read-only view")).to_be_visible(timeout=20_000)
    assert sup.locator("#btn-start").count() == 0
    sup.screenshot(path=str(artifacts / "robot-view.png"))
