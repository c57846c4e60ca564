"""The page's input mapping, run in Chromium on the modules the teleop page loads."""

from __future__ import annotations

from typing import Any

import pytest
from playwright.sync_api import Browser, Page

from tests.services import ApiServer

pytestmark = pytest.mark.browser


@pytest.fixture()
def page(api: ApiServer, browser: Browser) -> Page:
    page = browser.new_page()
    page.goto(f"{api.url}/")
    return page


def _run(page: Page, body: str) -> Any:
    """Evaluate ``body`` with the page's input modules imported as ``clutch`` and ``input``."""
    return page.evaluate(
        "async () => { const clutch = await import('/static/js/clutch.js');"
        " const input = await import('/static/js/input.js');"
        " const controller = await import('/static/js/controller.js');"
        f" {body} }}"
    )


def test_a_drag_moves_the_target_one_to_one_and_the_clutch_recentres(page: Page) -> None:
    result = _run(
        page,
        """
        const target = { pos: [0.4, -0.2, 1.0], quat: [0, 0.7071068, 0, 0.7071068] };
        const gizmo = new input.GizmoSource();
        const pose = (pos) => ({ arm: 1, phase: 'update', pos, quat: [1, 0, 0, 0] });
        gizmo.onViewerTarget({ ...pose([1.0, 1.0, 1.0]), phase: 'start' }, 0);
        const context = { targets: [null, target], clutch: false };
        const first = gizmo.poll(0.02, context, 10).poses[1];
        gizmo.onViewerTarget(pose([1.05, 1.0, 0.97]), 20);
        const moved = gizmo.poll(0.02, context, 30).poses[1];
        // Clutch: the hand goes far away, nothing is commanded, then motion resumes from here.
        const held = gizmo.poll(0.02, { ...context, clutch: true }, 40).poses[1];
        gizmo.onViewerTarget(pose([3.0, 3.0, 3.0]), 50);
        const moved2 = { pos: [0.45, -0.2, 0.97], quat: target.quat };
        const after = gizmo.poll(0.02, { targets: [null, moved2], clutch: false }, 60).poses[1];
        gizmo.onViewerTarget(pose([3.0, 3.1, 3.0]), 70);
        const resumed = gizmo.poll(0.02, { targets: [null, moved2], clutch: false }, 80).poses[1];
        gizmo.onViewerTarget({ ...pose([3.0, 3.1, 3.0]), phase: 'end' }, 90);
        const released = gizmo.poll(0.02, context, 100).poses[1];
        return { first, moved, held, after, resumed, released };
        """,
    )
    assert result["first"]["pos"] == pytest.approx([0.4, -0.2, 1.0])
    assert result["moved"]["pos"] == pytest.approx([0.45, -0.2, 0.97])  # same 5.8 cm
    assert result["moved"]["quat"] == pytest.approx([0, 0.7071068, 0, 0.7071068], abs=1e-6)
    assert result["held"] is None
    assert result["after"]["pos"] == pytest.approx([0.45, -0.2, 0.97])
    assert result["resumed"]["pos"] == pytest.approx([0.45, -0.1, 0.97])
    assert result["released"] is None


def test_keys_move_at_the_set_speed_and_actions_fire_once(page: Page) -> None:
    result = _run(
        page,
        """
        const keys = new input.KeyboardSource();
        keys.press('KeyW'); keys.press('KeyO'); keys.press('KeyF'); keys.press('KeyN');
        const first = keys.poll(0.02);
        keys.press('KeyN', true);  // auto-repeat is not a new press
        const second = keys.poll(0.02);
        keys.press('ShiftLeft');
        const fine = keys.poll(0.02);
        keys.press('Space');
        const clutched = keys.poll(0.02);
        keys.releaseAll();
        const none = keys.poll(0.02);
        const merged = input.mergeIntents([first, fine]);
        return { first, second, fine, clutched, none, merged };
        """,
    )
    assert result["first"]["dpos"][0] == pytest.approx([0.005, 0, 0])
    assert result["first"]["dpos"][1] == pytest.approx([0, 0, 0.005])
    assert result["first"]["gripperToggle"] == [True, False]
    assert result["first"]["actions"] == ["subtask"]
    assert result["second"]["actions"] == [] and result["second"]["gripperToggle"] == [False, False]
    assert result["fine"]["dpos"][0][0] == pytest.approx(0.001)
    assert result["clutched"]["clutch"] is True
    assert result["none"]["dpos"] == [[0, 0, 0], [0, 0, 0]]
    assert result["merged"]["dpos"][0][0] == pytest.approx(0.006)


def test_the_latency_meter_counts_each_command_once(page: Page) -> None:
    result = _run(
        page,
        """
        const meter = new controller.LatencyMeter();
        meter.observe({ seq: 5, t_client: 1000 }, 1020);
        meter.observe({ seq: 5, t_client: 1000 }, 1090);  // same command: no new sample
        meter.observe({ seq: 6, t_client: 1040 }, 1070);
        meter.observe({ seq: -1, t_client: 0 }, 1100);    // after a reset: nothing to measure
        return { samples: meter.samples, median: meter.median() };
        """,
    )
    assert result == {"samples": [20, 30], "median": 30}


def test_a_gamepad_moves_both_arms_and_its_buttons_act_on_press(page: Page) -> None:
    result = page.evaluate(
        """async () => {
        const input = await import('/static/js/input.js');
        const devices = await import('/static/js/devices.js');
        const button = (pressed, value = pressed ? 1 : 0) => ({ pressed, value });
        const buttons = Array.from({ length: 17 }, () => button(false));
        buttons[2] = button(true);   // X: left gripper
        buttons[5] = button(true);   // RB: right arm up
        buttons[9] = button(true);   // Start: start the episode
        const pad = { id: 'pad', connected: true, mapping: 'standard',
                      axes: [0, -1, 0.05, 0], buttons };
        const snapshot = devices.readGamepad({ getGamepads: () => [null, pad] });
        const source = new input.GamepadSource();
        source.update(snapshot);
        const first = source.poll(0.02);
        const held = source.poll(0.02);  // still pressed: no second toggle or action
        source.update(null);
        const gone = source.poll(0.02);
        return { first, held, gone };
        }"""
    )
    first = result["first"]
    assert first["dpos"][0] == pytest.approx([0.005, 0, 0])  # stick up: forward
    assert first["dpos"][1] == pytest.approx([0, 0, 0.005])  # deadzone hides the drift
    assert first["gripperToggle"] == [True, False] and first["actions"] == ["start"]
    assert result["held"]["gripperToggle"] == [False, False] and result["held"]["actions"] == []
    assert result["gone"]["dpos"] == [[0, 0, 0], [0, 0, 0]]
