"""The labeling pages in Chromium: a labeler goes from the queue through an episode and a
run of comparisons with the keyboard alone, and what they pressed is what the API stored.

Real API and Redis; episodes recorded by the real simulator and recorder with no fleet
(``tests/backend/replay/episodes.py``), Debian's Chromium through Playwright.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from tests.backend.replay.episodes import recorded_episode
from tests.browser.helpers import log_in
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser
FRAME_S = 0.02  # 50 Hz
PLAYER = "window.dfactoryLabel.player"


def _watch_errors(page: Page, expected: str | None = None) -> list[str]:
    """Script errors and refusals (the Content-Security-Policy's included) of the page,
    but for console errors containing ``expected``."""
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))

    def on_console(message: Any) -> None:
        if message.type == "error" and not (expected and expected in message.text):
            errors.append(message.text)

    page.on("console", on_console)
    return errors


def _press(page: Page, key: str, times: int = 1) -> None:
    for _ in range(times):
        page.keyboard.press(key)


def _now(page: Page) -> float:
    return float(page.evaluate(f"() => {PLAYER}.currentTime"))


def _shown_order(questions: list[dict[str, Any]]) -> list[str]:
    """Question keys in the order the page lists them: by subtask, whole-episode ones last."""
    ranked = sorted(questions, key=lambda q: (q["subtask"] is None, q["subtask"] or 0))
    return [q["key"] for q in ranked]


def test_a_labeler_labels_an_episode_from_the_queue_with_the_keyboard(
    browser: Browser, api: ApiServer, db: Session, settings: Settings, http: httpx.Client
) -> None:
    tutor = make_user(db, "tutor")
    lou = make_user(db, "labeler")
    admin = bearer(token_for(db, make_user(db, "admin")))
    recorded = [
        recorded_episode(db, settings.storage_dir, tutor.id, camera_hz=0, seed=seed)
        for seed in (1, 2)
    ]
    # Same start time: the queue goes oldest first, then by id.
    first, second = sorted(recorded, key=lambda e: e.file.episode_id)
    first_id = first.file.episode_id
    rubric = http.get("/api/tasks/pick_place/rubric", headers=admin).json()
    keys = _shown_order(rubric["questions"])
    answers = {key: i % 3 != 1 for i, key in enumerate(keys)}

    # The labeler lands on the queue; Enter starts the first queue with work in it.
    page = log_in(browser, api, lou.username)
    errors = _watch_errors(page)
    page.wait_for_url("**/label")
    expect(page.locator("#queue[data-ready]")).to_be_attached()
    selected = page.locator("#queue tr.selected")
    expect(selected).to_have_attribute("data-task", "pick_place")
    expect(selected).to_have_attribute("data-kind", "mcq")
    page.keyboard.press("Enter")
    page.wait_for_url(f"**/label/episode/{first_id}?kind=mcq")
    expect(page.locator("body[data-ready]")).to_be_attached(timeout=20_000)

    # Enter before the rubric is answered submits nothing and says why.
    page.keyboard.press("Enter")
    expect(page.locator("#status")).to_have_text(
        f"Answer every rubric question first: {len(keys)} left (Y / N)."
    )
    assert page.url.endswith(f"/label/episode/{first_id}?kind=mcq")

    # The replay plays and pauses with the keys.
    page.keyboard.press(" ")
    page.wait_for_function(f"() => {PLAYER}.currentTime > 0.3")
    page.keyboard.press(" ")
    assert page.evaluate(f"() => {PLAYER}.playing") is False

    # The rubric with Y/N (each answer moves on), ↑ back to change one.
    for key in keys:
        page.keyboard.press("y" if not answers[key] else "n")
    _press(page, "ArrowUp", len(keys) - 1)
    for key in keys:
        page.keyboard.press("y" if answers[key] else "n")
    expect(page.locator(".rubric-question[data-answer='']")).to_have_count(0)

    # A thumbs-down at a chosen time: 2 s and 7 frames after the first frame, then a note.
    page.keyboard.press("Home")
    start = _now(page)
    _press(page, "Shift+ArrowRight", 2)
    _press(page, "ArrowRight", 7)
    chosen = start + 107 * FRAME_S
    assert _now(page) == pytest.approx(chosen, abs=1e-4)
    page.keyboard.press("d")
    expect(page.locator("svg.timeline .tl-thumb-down")).to_have_count(1)
    page.keyboard.press("c")
    expect(page.locator("input.thumb-note")).to_be_focused()
    page.keyboard.type("knocks the object")  # typed letters are the note's, not keys
    page.keyboard.press("Enter")
    expect(page.locator("input.thumb-note")).not_to_be_focused()
    assert page.url.endswith("?kind=mcq")  # Enter in the note did not submit
    expect(page.locator("#quality button[aria-pressed='true']")).to_have_count(0)  # no B

    page.keyboard.press("b")  # quality: bad
    expect(page.locator("#quality button[data-quality='bad']")).to_have_attribute(
        "aria-pressed", "true"
    )

    # Markers start as the tutor's; ] selects the first and jumps to it, → ten frames on,
    # P moves it here.
    tutor_markers = dict(first.tutor_markers)
    subtasks = http.get("/api/tasks/pick_place", headers=admin).json()["subtasks"]
    assert set(tutor_markers) == set(subtasks)
    page.keyboard.press("]")
    assert _now(page) == pytest.approx(tutor_markers[subtasks[0]], abs=1e-4)
    _press(page, "ArrowRight", 10)
    moved_to = tutor_markers[subtasks[0]] + 10 * FRAME_S
    page.keyboard.press("p")
    expect(page.locator("svg.timeline .tl-marker-yours.tl-selected")).to_have_count(1)

    # Enter sends all four kinds and opens the next episode of the queue.
    page.keyboard.press("Enter")
    page.wait_for_url(f"**/label/episode/{second.file.episode_id}?kind=mcq")

    stored = http.get(f"/api/episodes/{first_id}/labels", headers=admin).json()
    for kind in ("mcq", "quality", "thumbs", "markers"):
        assert [label["labeler_id"] for label in stored[kind]] == [lou.id], kind
        assert stored[kind][0]["seconds_spent"] > 0
    assert stored["mcq"][0]["payload"]["answers"] == answers
    assert stored["quality"][0]["payload"]["quality"] == "bad"
    (event,) = stored["thumbs"][0]["payload"]["events"]
    assert event["up"] is False and event["note"] == "knocks the object"
    assert event["t_s"] == pytest.approx(chosen, abs=FRAME_S)
    markers = {m["index"]: m["t_s"] for m in stored["markers"][0]["payload"]["markers"]}
    assert sorted(markers) == [0, 1, 2]
    assert markers[0] == pytest.approx(moved_to, abs=FRAME_S)
    for index in (1, 2):
        assert markers[index] == pytest.approx(tutor_markers[subtasks[index]], abs=1e-4)

    # Home again: today's count, the recent labels, the stats.
    page.goto(f"{api.url}/label")
    row = page.locator("#queue tr[data-task='pick_place'][data-kind='mcq']")
    expect(row.locator("td[data-today]")).to_have_attribute("data-today", "1")
    expect(page.locator("#recent tbody tr[data-kind]")).to_have_count(4)
    expect(page.locator("#stat-labels")).to_contain_text("4")
    assert errors == []


def test_comparisons_are_picked_with_1_2_3_and_enter_and_show_no_tutor_or_outcome(
    browser: Browser, api: ApiServer, db: Session, settings: Settings, http: httpx.Client
) -> None:
    tutor = make_user(db, "tutor", username="tess")
    lou = make_user(db, "labeler")
    for seed in (1, 2, 3):  # three episodes: three pairs
        recorded_episode(db, settings.storage_dir, tutor.id, duration_s=2.0, camera_hz=0, seed=seed)
    page = log_in(browser, api, lou.username)
    # The queue's end is a 404 (nothing_to_label), which Chromium logs.
    errors = _watch_errors(page, expected="status of 404")
    page.goto(f"{api.url}/label/compare?task=pick_place")

    picked: dict[tuple[str, str], str] = {}
    for key, winner in (("2", "right"), ("1", "left"), ("3", "tie")):
        pair_attr = page.locator("body[data-pair]")
        expect(pair_attr).to_be_attached(timeout=20_000)
        page.wait_for_function("() => window.dfactoryCompare.state.ready")
        pair = page.evaluate("() => window.dfactoryCompare.state.pair")
        ids = (pair["left_episode_id"], pair["right_episode_id"])
        # Blind: neither the tutor nor the outcome, nor the markers that would give it away.
        headers = page.evaluate(
            "() => Object.values(window.dfactoryCompare.state.players).map((p) => p.replay.header)"
        )
        assert [(h["tutor_id"], h["outcome"]) for h in headers] == [(None, None)] * 2
        assert not [e for h in headers for e in h["events"] if e["kind"] == "outcome"]
        expect(page.locator(".tl-outcome, .tl-marker")).to_have_count(0)
        text = page.locator("main").inner_text()
        assert "tess" not in text and "success" not in text.lower()
        assert "failure" not in text.lower()

        page.keyboard.press(key)
        if winner != "tie":
            expect(page.locator(f"#side-{winner}")).to_have_class("compare-side chosen")
        picked[ids] = winner
        page.keyboard.press("Enter")
        if len(picked) < 3:
            page.wait_for_function("(ids) => document.body.dataset.pair !== ids", arg=":".join(ids))

    # The third pair was the last one: back on the queue, which says so.
    page.wait_for_url("**/label?empty=pick_place&kind=comparison")
    expect(page.locator("#queue-notice")).to_contain_text("Nothing left for you to label")
    mine = http.get("/api/labels?kind=comparison", headers=bearer(token_for(db, lou))).json()
    stored = {
        (c["left_episode_id"], c["right_episode_id"]): c["payload"]["winner"] for c in mine["items"]
    }
    assert stored == picked
    assert all(c["seconds_spent"] > 0 for c in mine["items"])
    assert errors == []


def test_a_tutor_opening_label_is_told_it_is_for_labelers(
    browser: Browser, api: ApiServer, db: Session
) -> None:
    make_user(db, "tutor", username="ada")
    page = log_in(browser, api, "ada")
    page.goto(f"{api.url}/label")
    expect(page.locator("#not-labeler")).to_be_visible()
    expect(page.locator("#not-labeler h2")).to_have_text("Labeling is for labelers")
    expect(page.locator("#not-labeler-links a[href='/tutor']")).to_be_visible()
    for hidden in ("#queue-card", "#stats-card", "#recent-card"):
        expect(page.locator(hidden)).to_be_hidden()
