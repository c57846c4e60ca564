"""A tutor whose connection drops: a countdown while the robot is kept for them, and when the
grace period runs out, a clear message on the page instead of a silent failure."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from tests.browser.helpers import FlakyLink, join_queue, log_in
from tests.factories import make_user
from tests.services import ApiServer

pytestmark = pytest.mark.browser
GRACE_S = 4.0


@pytest.fixture()
def settings(database_url: str, redis_url: str, tmp_path: Path) -> Settings:
    """The test settings with a short grace period (30 s by default)."""
    return Settings(
        environment="test",
        database_url=database_url,
        redis_url=redis_url,
        storage_dir=tmp_path / "storage",
        queue_grace_s=GRACE_S,
    )


def _recording(page: Page) -> None:
    page.wait_for_function("() => window.teleop && window.teleop.recording", timeout=15_000)


@pytest.fixture()
def link(api: ApiServer) -> Iterator[FlakyLink]:
    relay = FlakyLink(api.port)
    yield relay
    relay.close()


def test_the_grace_period_counts_down_and_its_end_is_explained_on_reconnect(
    link: FlakyLink, db: Session, fleet: subprocess.Popen[bytes], browser: Browser
) -> None:
    make_user(db, "tutor", username="ada")
    page = log_in(browser, link.url, "ada")
    join_queue(page)
    page.goto(f"{link.url}/teleop")
    page.wait_for_function("() => window.teleop && window.teleop.state", timeout=15_000)
    page.keyboard.press("Enter")
    _recording(page)

    link.cut()
    offline = page.locator("#offline")
    expect(offline).to_be_visible(timeout=5_000)
    expect(offline).to_contain_text("your robot is kept for")
    expect(offline).to_contain_text(f"Connection lost for more than {GRACE_S:g} s", timeout=8_000)
    page.wait_for_timeout(1500)  # the server's matcher runs every 0.5 s
    link.restore()

    notice = page.locator("#no-robot-notice")
    expect(notice).to_be_visible(timeout=15_000)
    expect(notice).to_have_text(
        f"You were disconnected for more than {GRACE_S:g} s: the episode ended as a failure "
        "and the robot went back to the fleet. Join the queue again to continue."
    )
    expect(offline).to_be_hidden()
