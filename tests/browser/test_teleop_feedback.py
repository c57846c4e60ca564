"""What the teleop page tells a tutor while the robot is busy and before a questionable
success is recorded, and what the robot list shows once a robot is free again.

Real API, Redis and fleet shard; Debian's Chromium through Playwright.
"""

from __future__ import annotations

import subprocess
import time

import pytest
from playwright.sync_api import Browser, Dialog, Page, expect
from sqlalchemy.orm import Session

from tests.backend.teleop.tutor import Tutor
from tests.browser.helpers import join_queue, log_in
from tests.factories import make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser
ROBOT = "s00-r000"
UNDETECTED = "The simulator did not detect success. Mark as success anyway?"


def _wait(page: Page, predicate: str, timeout_s: float = 15.0) -> None:
    page.wait_for_function(
        f"() => window.teleop && window.teleop.state && ({predicate})", timeout=timeout_s * 1000
    )


def _teleop_page(browser: Browser, api: ApiServer, username: str) -> Page:
    page = log_in(browser, api, username)
    join_queue(page, ROBOT)
    page.goto(f"{api.url}/teleop")
    _wait(page, f"window.teleop.robotId === '{ROBOT}' && window.teleop.state.state === 'idle'")
    return page


def test_the_page_shows_the_reset_and_asks_before_an_undetected_success(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes], browser: Browser
) -> None:
    make_user(db, "tutor", username="ada")
    page = _teleop_page(browser, api, "ada")
    # Every text the busy banner showed, however short the reset.
    page.evaluate(
        """() => {
          window.busyTexts = [];
          const busy = document.getElementById('busy');
          new MutationObserver(() => {
            if (!busy.hidden) window.busyTexts.push(busy.textContent.trim());
          }).observe(busy, { attributes: true, childList: true, subtree: true,
                              characterData: true });
        }"""
    )
    page.keyboard.press("Enter")
    _wait(page, "window.teleop.recording")
    assert "Resetting the workcell for a new episode…" in page.evaluate("window.busyTexts")
    expect(page.locator("#busy")).to_be_hidden()
    expect(page.locator("#btn-start")).to_be_disabled()

    # Nothing was done, so the simulator saw no success: Y asks first, and "no" changes nothing.
    asked: list[str] = []

    def dismiss(dialog: Dialog) -> None:
        asked.append(dialog.message)
        dialog.dismiss()

    page.once("dialog", dismiss)
    page.keyboard.press("KeyY")
    page.wait_for_timeout(800)
    assert asked == [UNDETECTED]
    assert page.evaluate("window.teleop.recording"), "a dismissed success ended the episode"

    def accept(dialog: Dialog) -> None:
        asked.append(dialog.message)
        dialog.accept()

    page.once("dialog", accept)
    page.click("#btn-success")
    _wait(page, "!window.teleop.recording && window.teleop.state.state === 'idle'")
    assert asked == [UNDETECTED, UNDETECTED]

    # The list says both: the tutor's success and the simulator's "not detected".
    page.goto(f"{api.url}/tutor")
    badge = page.locator("#episodes tbody tr[data-episode] .badge").first
    deadline = time.monotonic() + 15
    while "success" not in (badge.text_content() or "") and time.monotonic() < deadline:
        page.wait_for_timeout(300)
        page.reload()
        badge.wait_for()
    expect(badge).to_have_text("success (tutor) · not detected")
    expect(badge).to_have_class("badge disputed")


def test_an_idle_robot_shows_no_task_once_its_tutor_gave_it_back(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes], browser: Browser
) -> None:
    ada = make_user(db, "tutor", username="ada")
    make_user(db, "supervisor", username="sue")
    tutor = Tutor(api.url, token_for(db, ada))
    try:
        tutor.send(type="join", tasks=["pick_place"])
        assigned = tutor.wait_for("assigned")
        page = log_in(browser, api, "sue")
        page.wait_for_url("**/robots")
        task = page.locator(f"#robots tbody tr:has(td:text-is('{assigned['robot_id']}')) td").nth(2)
        expect(task).to_have_text("pick_place", timeout=10_000)  # held by ada
        tutor.send(type="leave")
        tutor.wait_for("queue", status="left")
    finally:
        tutor.close()
    expect(task).to_have_text("—", timeout=10_000)
    page.goto(f"{api.url}/robots/{assigned['robot_id']}")
    expect(page.locator("#robot-state")).to_have_text("idle", timeout=10_000)
    expect(page.locator("#robot-task")).to_have_text("—")
