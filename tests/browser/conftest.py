"""Fixtures of the browser tests: Debian's Chromium driven by Playwright, a real viewer."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import redis
from playwright.sync_api import Browser, sync_playwright

from backend.config import Settings
from tests.viewer.process import viewer_process

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


@pytest.fixture()
def viewer(settings: Settings, redis_client: redis.Redis) -> Iterator[str]:
    with viewer_process(settings, redis_client) as url:
        yield url


@pytest.fixture(scope="package")
def chromium() -> Iterator[Browser]:
    """One Chromium for the browser tests: launching it costs about a second per test."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium (make test does)")
    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield launched
        launched.close()


@pytest.fixture()
def browser(chromium: Browser) -> Iterator[Browser]:
    """The shared Chromium; every context a test opens (its cookies, storage, pages) is
    closed after it, so each test starts as on a fresh browser."""
    yield chromium
    for context in chromium.contexts:
        context.close()


@pytest.fixture()
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
