"""The replay page shows an episode's rendered video beside the 3D view, on the replay's
clock: seeking the replay seeks the video, playing plays it.

Real API, an episode recorded by the real simulator, videos rendered by the render job's
code, Debian's Chromium through Playwright.
"""

from __future__ import annotations

import pytest
from playwright.sync_api import Browser, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.episodes.service import RENDERS_SUBDIR
from sim_fleet.episode_reader import read_episode
from tests.backend.replay.episodes import recorded_episode
from tests.browser.helpers import log_in
from tests.factories import make_user
from tests.services import ApiServer
from workers.render.video import VideoSpec, render_videos

pytestmark = pytest.mark.browser
PLAYER = "window.dfactoryReplay.player"


def test_the_replay_shows_the_rendered_video_on_its_clock(
    browser: Browser, api: ApiServer, db: Session, settings: Settings
) -> None:
    episode = recorded_episode(db, settings.storage_dir, None, duration_s=3.0, camera_hz=0)
    out = settings.artifacts_dir / RENDERS_SUBDIR / episode.file.episode_id
    out.mkdir(parents=True)
    render_videos(
        read_episode(episode.file.path), VideoSpec(("head_cam", "left_wrist_cam"), 10, 64, 48), out
    )
    page = log_in(browser, api, make_user(db, "labeler").username)
    page.goto(f"{api.url}/episodes/{episode.file.episode_id}/replay")
    page.wait_for_function(f"() => {PLAYER}?.timing.firstFrameMs > 0", timeout=20_000)
    expect(page.locator("#video-card")).to_be_visible()
    expect(page.locator("#video-camera option")).to_have_text(["head_cam", "left_wrist_cam"])
    page.wait_for_function("() => document.querySelector('#video').readyState >= 1")

    page.evaluate(f"{PLAYER}.seek(2.0)")
    page.wait_for_function(
        f"() => Math.abs(document.querySelector('#video').currentTime"
        f" - ({PLAYER}.currentTime - {PLAYER}.startTime)) < 0.05"
    )
    page.select_option("#video-camera", "left_wrist_cam")
    page.wait_for_function(
        "() => document.querySelector('#video').src.endsWith('/videos/left_wrist_cam')"
        " && document.querySelector('#video').currentTime > 1.5"
    )
    page.evaluate(f"{PLAYER}.seek(0); {PLAYER}.play()")
    page.wait_for_function("() => !document.querySelector('#video').paused")
    page.evaluate(f"{PLAYER}.pause()")
    page.wait_for_function("() => document.querySelector('#video').paused")
    page.context.close()
