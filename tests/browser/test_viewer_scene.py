"""What the 3D view shows a new user: the table's objects from the default camera, and the
commanded target as a ghost around each gripper, with a line to it while the two part.

Real API, Redis, fleet shard and viewer process; Debian's Chromium through Playwright.
"""

from __future__ import annotations

import subprocess
import time
from typing import Any

import numpy as np
import pytest
import redis
from playwright.sync_api import Browser, WebSocket, expect
from sqlalchemy.orm import Session

from sim_fleet import bus
from sim_fleet.robot import model as sonny
from tests.backend.teleop.tutor import Tutor
from tests.browser.helpers import close_viewer_notice, log_in, scene_messages, screenshot_rgb
from tests.factories import make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser
ROBOT = "s00-r000"
# pick_place's layout for this seed puts the small box 0.42 m in front of the robot, the
# closest the task places anything: hidden behind the head from a camera behind it.
NEAR_SEED = 25


def test_the_default_camera_sees_the_objects_and_the_ghost_shows_around_the_grippers(
    api: ApiServer,
    db: Session,
    fleet: subprocess.Popen[bytes],
    viewer: str,
    browser: Browser,
    redis_client: redis.Redis,
) -> None:
    make_user(db, "supervisor", username="sue")
    ada = make_user(db, "tutor", username="ada")
    bus.send_control(redis_client, ROBOT, "reset", task="pick_place", seed=NEAR_SEED)
    page = log_in(browser, api, "sue")
    messages: list[dict[str, Any]] = []

    def record(ws: WebSocket) -> None:
        if ws.url.endswith(f"/viewer/{ROBOT}"):
            ws.on(
                "framereceived",
                lambda frame: (
                    messages.extend(scene_messages(frame)) if isinstance(frame, bytes) else None
                ),
            )

    page.on("websocket", record)
    page.goto(f"{api.url}/robots/{ROBOT}")
    view = page.frame_locator("#viewer")
    expect(view.get_by_text("read-only view")).to_be_visible(timeout=30_000)
    close_viewer_notice(view, page)
    page.wait_for_timeout(1500)
    laid_out = screenshot_rgb(page, "#viewer")
    bus.send_control(redis_client, ROBOT, "reset", task=None)  # every object parked
    changed = 0
    deadline = time.monotonic() + 15
    while changed <= 40 and time.monotonic() < deadline:
        page.wait_for_timeout(500)
        cleared = screenshot_rgb(page, "#viewer")
        changed = int((np.abs(laid_out.astype(int) - cleared).max(axis=2) > 24).sum())
    assert changed > 40, "the object on the table is hidden from the default camera"

    # The ghost is a translucent shell larger than the palm and pads it stands for, so a
    # reached target still shows, in a colour far from the dark gripper.
    ghost = next(m for m in messages if m.get("name") == "/ghost" and "props" in m)["props"]
    model = sonny.build_model()
    sizes = np.array(
        [
            model.geom(f"{arm}_{part}").size
            for arm in ("left", "right")
            for part in ("palm", "pad_a", "pad_b")
        ]
    )
    scales = np.asarray(ghost["batched_scales"]).reshape(-1, 3)
    assert np.all(scales >= sizes + 0.005), "the ghost hides inside the gripper"
    assert 0.2 <= ghost["opacity"] < 0.8
    hand = np.asarray(model.geom("left_palm").rgba[:3]) * 255
    colors = np.asarray(ghost["batched_colors"]).reshape(-1, 3)
    assert np.all(np.linalg.norm(colors - hand, axis=1) > 150)
    assert any(m.get("name") == "/ghost-line" and "props" in m for m in messages)

    # A target the gripper has not reached yet gets a line from the gripper to it.
    tutor = Tutor(api.url, token_for(db, ada))
    try:
        tutor.send(type="join", tasks=["pick_place"])
        tutor.wait_for("assigned", robot_id=ROBOT)
        tutor.wait_for("state", state="idle")
        tutor.send(type="start")
        tutor.wait_for("state", state="teleop", timeout_s=15)
        shown = len(messages)
        for _ in range(10):
            tutor.command(kind="delta", dpos=[[0.0, 0.0, 0.03], [0.0, 0.0, 0.0]])
            page.wait_for_timeout(30)
        # Reached, then held (no command for 200 ms): the line goes again.
        deadline = time.monotonic() + 10
        while _line_visibility(messages[shown:])[-1:] != [False] and time.monotonic() < deadline:
            page.wait_for_timeout(200)
    finally:
        tutor.close()
    line = _line_visibility(messages[shown:])
    # Shown while the target leads the gripper, gone once held (a busy machine may still
    # deliver one update from before the first command).
    assert True in line and line[-1:] == [False], f"line visibility {line}"


def _line_visibility(messages: list[dict[str, Any]]) -> list[bool]:
    return [
        bool(m["visible"])
        for m in messages
        if m.get("type") == "SetSceneNodeVisibilityMessage" and m.get("name") == "/ghost-line"
    ]
