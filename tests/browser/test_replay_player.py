"""The replay player in Chromium: its forward kinematics are MuJoCo's, and its keys, speed
and timeline do what a labeler expects.

Real API and Redis, an episode recorded by the real simulator and recorder, Debian's
Chromium through Playwright.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from sim_fleet.episode_reader import read_episode
from sim_fleet.robot import model as sonny
from sim_fleet.robot.workcell import OBJECT_NAMES
from tests.backend.replay.episodes import recorded_episode
from tests.browser.helpers import log_in
from tests.factories import make_user
from tests.services import ApiServer
from viewer.scene import RobotPoser, WorkcellGeometry

pytestmark = pytest.mark.browser
PLAYER = "window.dfactoryReplay.player"
FRAME_S = 0.02  # 50 Hz


def _open_replay(browser: Browser, api: ApiServer, db: Session, episode_id: str) -> Page:
    page = log_in(browser, api, make_user(db, "labeler").username)
    page.goto(f"{api.url}/episodes/{episode_id}/replay")
    page.wait_for_function(f"() => {PLAYER}?.timing.firstFrameMs > 0", timeout=20_000)
    expect(page.locator("#btn-play")).to_be_enabled()
    return page


def _mujoco_geoms(model: mujoco.MjModel, data: mujoco.MjData, episode: Any, k: int) -> None:
    """Poses the model at frame k of the recording, from the float32 values the payload has."""
    n = len(sonny.joint_names())
    data.qpos[:n] = episode.qpos[k].astype(np.float32)
    for row, name in enumerate(OBJECT_NAMES):
        adr = model.jnt_qposadr[model.joint(name).id]
        data.qpos[adr : adr + 3] = episode.object_pos[k, row].astype(np.float32)
        data.qpos[adr + 3 : adr + 7] = episode.object_quat[k, row].astype(np.float32)
    mujoco.mj_kinematics(model, data)


def _quat_mat(quat: list[float]) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=float))
    return out.reshape(3, 3)


def test_the_players_forward_kinematics_are_mujocos(
    browser: Browser, api: ApiServer, db: Session, settings: Settings
) -> None:
    episode = recorded_episode(db, settings.storage_dir, None, duration_s=4.0, camera_hz=0)
    recorded = read_episode(episode.file.path)
    page = _open_replay(browser, api, db, episode.file.episode_id)
    frames = [0, 45, 90, 140, recorded.frame_count - 1]  # home, reach, grasp, carry, place
    js = page.evaluate(
        """(frames) => frames.map((k) => {
            const p = window.dfactoryReplay.player;
            const geoms = p.geomPoses(k);
            const ghost = [0, 1].flatMap((arm) => p.kinematics
                .ghostPoses(arm, p.replay.targetPos(k, arm), p.replay.targetQuat(k, arm))
                .map((g) => Array.from(g.pos)));
            return { geoms, ghost };
        })""",
        frames,
    )
    model = sonny.build_model()
    data = mujoco.MjData(model)
    drawn = [g for g in range(model.ngeom) if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
    poser = RobotPoser(WorkcellGeometry(model))
    for k, poses in zip(frames, js, strict=True):
        _mujoco_geoms(model, data, recorded, k)
        assert len(poses["geoms"]) == len(drawn)
        for g, pose in zip(drawn, poses["geoms"], strict=True):
            np.testing.assert_allclose(pose["pos"], data.geom_xpos[g], atol=1e-4, err_msg=f"{k}")
            np.testing.assert_allclose(
                _quat_mat(pose["quat"]), data.geom_xmat[g].reshape(3, 3), atol=1e-4
            )
        # The ghost is where the 3D viewer draws it for the same state.
        state = {
            "qpos": recorded.qpos[k].astype(np.float32),
            "object_pos": recorded.object_pos[k].astype(np.float32),
            "object_quat": recorded.object_quat[k].astype(np.float32),
            "target_pos": recorded.target_pos[k].astype(np.float32),
            "target_quat": recorded.target_quat[k].astype(np.float32),
        }
        np.testing.assert_allclose(poses["ghost"], poser.pose(state).ghost_positions, atol=1e-4)
    # The arm really moved between the frames compared (the test is not of a still robot).
    grasp = next(p["pos"] for p in js[2]["geoms"] if p["name"] == "right_pad_a")
    home = next(p["pos"] for p in js[0]["geoms"] if p["name"] == "right_pad_a")
    assert np.linalg.norm(np.subtract(grasp, home)) > 0.1


def _player(page: Page, expression: str) -> Any:
    return page.evaluate(f"() => {{ const p = {PLAYER}; return {expression}; }}")


def test_keys_speed_and_the_timeline_drive_the_player(
    browser: Browser, api: ApiServer, db: Session, settings: Settings
) -> None:
    episode = recorded_episode(db, settings.storage_dir, None, duration_s=4.0, camera_hz=10.0)
    page = _open_replay(browser, api, db, episode.file.episode_id)
    start = _player(page, "p.currentTime")
    assert start == pytest.approx(FRAME_S) and _player(page, "p.frame") == 0

    # Space plays; time runs on the wall clock × speed, however fast frames are drawn.
    page.keyboard.press(" ")
    page.wait_for_function(f"() => {PLAYER}.currentTime > {start + 0.1}")
    expect(page.locator("#btn-play")).to_contain_text("Pause")
    page.keyboard.press("l")  # faster: 2×
    assert _player(page, "p.speed") == 2
    expect(page.locator("#speed")).to_have_value("2")
    rate = page.evaluate(
        f"""async () => {{
            const p = {PLAYER};
            const [t0, w0] = [p.currentTime, performance.now()];
            await new Promise((resolve) => setTimeout(resolve, 300));
            return (p.currentTime - t0) / ((performance.now() - w0) / 1000);
        }}"""
    )
    assert rate == pytest.approx(2.0, rel=0.05)
    page.keyboard.press(" ")
    assert _player(page, "p.playing") is False
    paused = _player(page, "[p.currentTime, p.frameTime(p.frame), p.frame]")
    assert paused[0] == paused[1]  # paused on the frame shown, so a label lands on it

    # → steps one frame (one frame period later), ← back; J slows down, K pauses.
    page.keyboard.press("ArrowRight")
    t, frame = _player(page, "[p.currentTime, p.frame]")
    assert frame == paused[2] + 1 and t - paused[0] == pytest.approx(FRAME_S, abs=1e-5)
    page.keyboard.press("ArrowLeft")
    assert _player(page, "p.frame") == paused[2]
    page.keyboard.press("j")
    page.keyboard.press("j")
    assert _player(page, "p.speed") == 0.5
    page.keyboard.press("l")  # paused: L plays (at 0.5×)
    assert _player(page, "p.playing") is True
    page.keyboard.press("k")
    assert _player(page, "p.playing") is False
    page.keyboard.press("End")
    assert _player(page, "p.frame") == _player(page, "p.frameCount - 1")
    page.keyboard.press("Home")
    assert _player(page, "p.frame") == 0

    # Clicking the timeline seeks to the time under the pointer; dragging scrubs.
    svg = page.locator("svg.timeline")
    box = svg.bounding_box()
    assert box is not None
    x_at = page.evaluate("(t) => window.dfactoryReplay.timeline.x(t)", 2.5)
    page.mouse.click(box["x"] + x_at, box["y"] + box["height"] / 2)
    px_s = page.evaluate(
        "() => window.dfactoryReplay.timeline.timeAt(1) - window.dfactoryReplay.timeline.timeAt(0)"
    )
    assert abs(_player(page, "p.currentTime") - 2.5) <= FRAME_S / 2 + px_s
    expect(page.locator("#time")).to_have_text("0:02.50")
    page.mouse.move(box["x"] + x_at, box["y"] + 10)
    page.mouse.down()
    page.mouse.move(box["x"] + x_at / 2, box["y"] + 10, steps=4)
    page.mouse.up()
    assert abs(_player(page, "p.currentTime") - 1.25) <= FRAME_S / 2 + px_s

    # Markers and thumbs are drawn at their times, in distinct shapes.
    page.evaluate(
        """() => window.dfactoryReplay.timeline.setThumbs([
            { t_s: 0.8, up: true, note: 'clean grasp' }, { t_s: 3.1, up: false, note: '' }])"""
    )
    header = _player(page, "p.replay.header")
    expected = [("tutor", m["t_s"]) for m in header["markers"]["tutor"]] + [
        ("sim", m["t_s"]) for m in header["markers"]["sim"]
    ]
    assert len(expected) >= 4
    for source, t_s in expected:
        node = svg.locator(f".tl-marker-{source}[data-t='{t_s}']")
        _assert_centred_at(page, node, box["x"], t_s)
    assert svg.locator(".tl-marker-tutor").first.evaluate("n => n.tagName") == "path"
    assert svg.locator(".tl-marker-sim").first.evaluate("n => n.tagName") == "circle"
    _assert_centred_at(page, svg.locator(".tl-thumb-up"), box["x"], 0.8)
    _assert_centred_at(page, svg.locator(".tl-thumb-down"), box["x"], 3.1)
    expect(svg.locator(".tl-thumb-up title")).to_have_text("▲ up at 0:00.80: clean grasp")
    expect(svg.locator(".tl-intervention")).to_have_count(1)
    expect(svg.locator(f".tl-outcome-{episode.outcome}")).to_have_count(1)

    # The camera shows the recorded image nearest to the current time.
    camera_t = np.asarray(header["cameras"][0]["t_s"])
    camera = page.locator("#camera")
    for key in ("Home", "End"):
        page.keyboard.press(key)
        now = _player(page, "p.currentTime")
        nearest = int(np.argmin(np.abs(camera_t - now)))
        expect(camera).to_have_attribute("data-camera-frame", str(nearest))


def _assert_centred_at(page: Page, node: Any, svg_left: float, t_s: float) -> None:
    box = node.bounding_box()
    assert box is not None, t_s
    x = page.evaluate("(t) => window.dfactoryReplay.timeline.x(t)", t_s)
    assert box["x"] + box["width"] / 2 == pytest.approx(svg_left + x, abs=1.0), t_s


def test_two_synced_players_play_seek_and_speed_together(
    browser: Browser, api: ApiServer, db: Session, settings: Settings
) -> None:
    short = recorded_episode(db, settings.storage_dir, None, duration_s=2.0, camera_hz=0)
    long = recorded_episode(db, settings.storage_dir, None, duration_s=3.0, camera_hz=0, seed=2)
    page = _open_replay(browser, api, db, short.file.episode_id)
    # A second player on the page, blind, as a comparison page has side by side.
    page.evaluate(
        """async (id) => {
            const { ReplayPlayer } = await import('/static/js/replay/player.js');
            const box = document.createElement('div');
            box.className = 'replay-stage';
            document.querySelector('.replay-main').append(box);
            const right = new ReplayPlayer(box, { episodeId: id, blind: true });
            await right.ready;
            window.dfactoryReplay.player.syncWith(right);
            window.right = right;
        }""",
        long.file.episode_id,
    )
    both = "[window.dfactoryReplay.player, window.right]"
    assert page.evaluate("() => window.right.replay.header.tutor_id") is None
    page.evaluate("() => window.right.seek(1.5)")
    assert page.evaluate(f"() => {both}.map((p) => p.currentTime)") == pytest.approx([1.5, 1.5])
    page.evaluate("() => window.right.setSpeed(4)")
    assert page.evaluate("() => window.dfactoryReplay.player.speed") == 4
    page.keyboard.press(" ")  # the page's keys drive the left player, and so both
    assert page.evaluate(f"() => {both}.map((p) => p.playing)") == [True, True]
    # The shorter episode holds its last frame while the longer one plays on to its end.
    page.wait_for_function("() => !window.right.playing", timeout=5_000)
    left, right = page.evaluate(f"() => {both}.map((p) => [p.frame, p.frameCount, p.currentTime])")
    assert left[0] == left[1] - 1 and right[0] == right[1] - 1
    assert right[2] == pytest.approx(3.0) and left[2] == pytest.approx(2.0)
    page.keyboard.press("Home")
    assert page.evaluate(f"() => {both}.map((p) => p.frame)") == [0, 0]
