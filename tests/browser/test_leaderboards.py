"""The leaderboards in Chromium: a supervisor sees every tutor and labeler with the task
medians, sparklines, drift badges and the chart of mean R; a tutor sees their own row and
the medians, nobody else's name; a labeler their own labeler row.

Real API and Redis; the data set of ``tests/backend/leaderboards/data.py`` (numbers worked
out there and in ``tests/backend/leaderboards/test_router.py``).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from tests.backend.leaderboards.data import Board, build_board
from tests.browser.helpers import log_in
from tests.services import ApiServer

pytestmark = pytest.mark.browser


@pytest.fixture()
def board(api: ApiServer, http: httpx.Client, db: Session) -> Board:
    return build_board(db, http, dt.datetime.now(dt.UTC))


def _open(browser: Browser, api: ApiServer, who: str) -> tuple[Page, list[str]]:
    page = log_in(browser, api, who)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(f"{api.url}/leaderboards")
    expect(page.locator("body[data-ready]")).to_be_attached()
    return page, errors


def _key(board: Board, name: str, task: str = "pick_place") -> str:
    return f"{board.users[name].id}:{task}"


def _row(page: Page, key: str) -> Any:
    return page.locator(f"#tutors tbody tr[data-key='{key}']")


def _chart(page: Page) -> dict[str, Any]:
    return dict(
        page.evaluate(
            """() => {
              const chart = window.dfactoryBoards.chart;
              return {
                names: chart.points.map((p) => p.name),
                bars: chart.bars.filter(Boolean).length,
                ticks: chart.ticks.length,
              };
            }"""
        )
    )


def test_a_supervisor_sees_every_row_sorts_them_and_reads_trend_and_drift(
    browser: Browser, api: ApiServer, board: Board
) -> None:
    page, errors = _open(browser, api, "sue")
    expect(page.locator("#nav a[href='/leaderboards']")).to_have_text("Leaderboards")
    tutors = page.locator("#tutors tbody tr:not(.median)")
    expect(tutors).to_have_count(4)
    # Best mean R first (bob 8, ada 5 with success 2/3, carl 5 with 1/2), no R last.
    keys = [tutors.nth(i).get_attribute("data-key") for i in range(4)]
    assert keys == [
        _key(board, "bob"),
        _key(board, "ada"),
        _key(board, "carl"),
        _key(board, "bob", "handover"),
    ]
    ada = _row(page, _key(board, "ada"))
    expect(ada.locator("td[data-col='mean_reward']")).to_contain_text("5.0")
    expect(ada.locator("td[data-col='success_rate']")).to_have_text("67%")
    expect(ada.locator("td[data-col='median_success_s']")).to_have_text("25 s")
    expect(ada.locator("td[data-col='episodes_per_hour']")).to_have_text("180")
    expect(ada.locator("td[data-col='thumbs_down_per_min']")).to_contain_text("4.50")
    # One median row per task, under the tutors.
    medians = page.locator("#tutors tbody tr.median")
    expect(medians).to_have_count(2)
    expect(
        page.locator("#tutors tr[data-key='median:pick_place'] td[data-col='tutor']")
    ).to_have_text("median of 3 tutors")
    # Sparklines: a dot per window with an R (ada's three episodes share the last window;
    # carl's fall in three windows), and carl's drift badges (R and success up).
    assert ada.locator("svg.spark").get_attribute("data-points") == "1"
    carl = _row(page, _key(board, "carl"))
    assert carl.locator("svg.spark").get_attribute("data-points") == "3"
    expect(carl.locator(".badge.drift")).to_have_count(2)
    expect(carl.locator(".badge.drift[data-metric='R']")).to_have_text("R ▲ +6.0")
    expect(carl.locator(".badge.drift[data-metric='success']")).to_have_class(
        "badge drift drift-good"
    )
    expect(ada.locator(".badge.drift")).to_have_count(0)
    # The chart: a bar per row with an R and the task median across each.
    chart = _chart(page)
    assert chart == {
        "names": ["bob · pick_place", "ada · pick_place", "carl · pick_place"],
        "bars": 3,
        "ticks": 3,
    }

    # Sorting by success rate (high first), then again (low first): the chart follows.
    page.click("#tutors th[data-col='success_rate'] button")
    keys = [tutors.nth(i).get_attribute("data-key") for i in range(4)]
    assert keys[0] == _key(board, "bob") and keys[-1] == _key(board, "bob", "handover")
    page.click("#tutors th[data-col='success_rate'] button")
    expect(tutors.first).to_have_attribute("data-key", _key(board, "bob", "handover"))
    assert _chart(page)["names"][0] == "carl · pick_place"

    # Labelers: every labeler, gold agreement first, and the median row.
    labelers = page.locator("#labelers tbody tr:not(.median)")
    expect(labelers).to_have_count(3)
    lou = page.locator(f"#labelers tr[data-key='{board.users['lou'].id}']")
    expect(lou.locator("td[data-col='gold_agreement']")).to_contain_text("100%")
    expect(lou.locator("td[data-col='peer_agreement']")).to_contain_text("25%")
    assert labelers.first.get_attribute("data-key") == str(board.users["lou"].id)

    # One task, a wider window: carl has nothing before it to drift from.
    page.select_option("#task", "pick_place")
    page.select_option("#window", "30")
    expect(page).to_have_url(f"{api.url}/leaderboards?task=pick_place&window=30")
    expect(tutors).to_have_count(3)
    expect(carl.locator(".badge.drift")).to_have_count(0)
    # Still sorted by success, low first.
    assert _chart(page)["names"] == ["carl", "ada", "bob"]
    assert errors == []


def test_a_tutor_sees_their_own_row_and_the_medians_a_labeler_their_own(
    browser: Browser, api: ApiServer, board: Board
) -> None:
    page, errors = _open(browser, api, "ada")
    expect(page.locator("#tutors tbody tr:not(.median)")).to_have_count(1)
    expect(_row(page, _key(board, "ada"))).to_be_visible()
    expect(page.locator("#tutors-mine")).to_be_visible()
    # The median of her task only (she has no handover episode).
    expect(page.locator("#tutors tbody tr.median")).to_have_count(1)
    expect(
        page.locator("#tutors tr[data-key='median:pick_place'] td[data-col='mean_reward']")
    ).to_have_text("5.0")
    expect(page.locator("#labelers-card")).to_be_hidden()
    body = page.locator("main").inner_text()
    assert "bob" not in body and "carl" not in body and "lou" not in body
    assert _chart(page) == {"names": ["pick_place"], "bars": 1, "ticks": 1}
    expect(page.locator("#compare-title")).to_have_text("Your mean R per task")

    labeler, labeler_errors = _open(browser, api, "lena")
    expect(labeler.locator("#tutors-card")).to_be_hidden()
    expect(labeler.locator("#labelers tbody tr:not(.median)")).to_have_count(1)
    expect(labeler.locator(f"#labelers tr[data-key='{board.users['lena'].id}']")).to_be_visible()
    expect(labeler.locator("#labelers-mine")).to_be_visible()
    expect(labeler.locator("#labelers tr.median td[data-col='gold_agreement']")).to_have_text("50%")
    assert errors == [] and labeler_errors == []


def test_an_older_answer_arriving_last_does_not_replace_the_newer_filter(
    browser: Browser, api: ApiServer, board: Board
) -> None:
    page, errors = _open(browser, api, "sue")
    carl = _row(page, _key(board, "carl"))
    expect(carl.locator(".badge.drift")).to_have_count(2)
    # Hold back the answer for one task over 7 days (carl drifts there) ...
    held: list[Any] = []
    page.route(lambda url: "/tutors?window_days=7&task=pick_place" in url, held.append)
    page.select_option("#task", "pick_place")
    # ... while the window goes to 30 days (no drift) and that answer is shown.
    page.select_option("#window", "30")
    expect(page.locator("#tutors tbody tr:not(.median)")).to_have_count(3)
    expect(page.locator("#tutors-total")).to_contain_text("pick_place")
    assert page.evaluate("() => window.dfactoryBoards.state.tutors.window_days") == 30
    assert len(held) == 1
    with page.expect_response(lambda r: "window_days=7&task=pick_place" in r.url):
        held[0].continue_()
    # Its answer has come (and had time to be read): the page still shows 30 days.
    page.evaluate("() => new Promise((resolve) => setTimeout(resolve, 200))")
    assert page.evaluate("() => window.dfactoryBoards.state.tutors.window_days") == 30
    expect(carl.locator(".badge.drift")).to_have_count(0)
    assert errors == []
