"""Quality control in Chromium: /labelers shows each labeler's numbers, sorts, and charts
them; a labeler sees only their own row; an admin marks gold on the episode page and the
labelers' gold agreement on /labelers follows.

Real API and Redis; labels given over REST by labeler accounts, on episode rows
(``tests.factories.make_episode``) and, where the page must replay one, on an episode
recorded by the real simulator (``tests/backend/replay/episodes.py``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.config import Settings
from tests.backend.replay.episodes import recorded_episode
from tests.browser.helpers import log_in
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser


def _watch_errors(page: Page) -> list[str]:
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    return errors


def _label(
    http: httpx.Client, who: dict[str, str], episode_id: str, kind: str, body: dict[str, Any]
) -> None:
    res = http.post(f"/api/episodes/{episode_id}/labels/{kind}", json=body, headers=who)
    assert res.status_code == 201, res.text


def _open_qc(page: Page, base: str) -> None:
    page.goto(f"{base}/labelers")
    expect(page.locator("body[data-ready]")).to_be_attached()


def _cell(page: Page, user: User, col: str) -> str:
    return page.locator(f"#labelers tr[data-labeler='{user.id}'] td[data-col='{col}']").inner_text()


def _shown_order(page: Page) -> list[str]:
    return page.locator("#labelers tbody td[data-col='labeler']").all_inner_texts()


def _bars(page: Page) -> list[dict[str, Any]]:
    """The gold chart's bars as drawn, each with its name and the colour at its middle."""
    return list(
        page.evaluate(
            """() => {
              const chart = window.dfactoryQc.charts.gold;
              const ctx = chart.plot.ctx;
              return chart.bars.filter(Boolean).map((b) => ({
                name: chart.points[b.index].name,
                height: b.height,
                rgba: Array.from(ctx.getImageData(
                  Math.round(b.left + b.width / 2), Math.round(b.top + b.height / 2), 1, 1,
                ).data),
              }));
            }"""
        )
    )


def test_a_supervisor_sees_every_labeler_sorts_them_and_reads_the_charts(
    browser: Browser, api: ApiServer, db: Session, http: httpx.Client, artifacts: Path
) -> None:
    lena, liam, lisa = (make_user(db, "labeler", username=n) for n in ("lena", "liam", "lisa"))
    make_user(db, "supervisor", username="sue")
    make_user(db, "tutor", username="tom")
    admin = bearer(token_for(db, make_user(db, "admin")))
    as_ = {u.username: bearer(token_for(db, u)) for u in (lena, liam, lisa)}
    e1, e2, e3 = (make_episode(db).id for _ in range(3))
    rubric = http.get("/api/tasks/pick_place/rubric", headers=admin).json()
    keys = [q["key"] for q in rubric["questions"]]
    every_yes = dict.fromkeys(keys, True)
    first_no = {**every_yes, keys[0]: False}

    # Quality: e1 good, good, bad; e2 bad, medium; e3 good, good. A rubric on e1 by two.
    for who, episode, quality, spent in (
        ("lena", e1, "good", 10.0),
        ("lena", e2, "bad", 20.0),
        ("lena", e3, "good", 30.0),
        ("liam", e1, "good", 12.0),
        ("liam", e2, "medium", 18.0),
        ("lisa", e1, "bad", 50.0),
        ("lisa", e3, "good", 70.0),
    ):
        _label(http, as_[who], episode, "quality", {"quality": quality, "seconds_spent": spent})
    for who, answers, spent in (("lena", every_yes, 40.0), ("liam", first_no, 30.0)):
        body = {"rubric_id": rubric["id"], "answers": answers, "seconds_spent": spent}
        _label(http, as_[who], e1, "mcq", body)
    # Gold: e1 good (and every rubric answer yes), e2 bad.
    for episode, kind, expected in (
        (e1, "quality", {"quality": "good"}),
        (e2, "quality", {"quality": "bad"}),
        (e1, "mcq", {"rubric_id": rubric["id"], "answers": every_yes}),
    ):
        res = http.post(
            f"/api/episodes/{episode}/gold",
            json={"kind": kind, "expected": expected},
            headers=admin,
        )
        assert res.status_code == 201, res.text

    page = log_in(browser, api, "sue")
    errors = _watch_errors(page)
    expect(page.locator("#nav a[href='/labelers']")).to_have_text("Labelers")
    _open_qc(page, api.url)
    expect(page.locator("#labelers tbody tr[data-labeler]")).to_have_count(3)
    expect(page.locator("#only-mine")).to_be_hidden()

    # Krippendorff's α of the quality labels, by hand: coincidences good–good 3,
    # good–bad 1 + 1, bad–medium 1 + 1 over n = 7 pairable values (good 4, bad 2, medium 1):
    # D_o = 4/7, D_e = 2 (4·2 + 4·1 + 2·1) / (7·6) = 2/3, α = 1 − (4/7)/(2/3) = 1/7.
    tile = page.locator("#alpha li[data-kind='quality']")
    expect(tile.locator(".alpha-value")).to_have_text("0.14")
    assert float(tile.locator(".alpha-value").get_attribute("data-value") or "") == pytest.approx(
        1 / 7
    )
    expect(tile).to_have_class("low")
    expect(tile.locator(".alpha-note")).to_contain_text("3 items with 2+ labels")
    # Kinds nobody labeled are left out of the table.
    assert page.locator("#labelers th[data-col='labels.thumbs']").count() == 0

    # Counts, median time, agreement with gold and with each other, by hand.
    n = len(keys)
    expected = {
        lena: {
            "labels.total": "4",
            "labels.quality": "3",
            "labels.mcq": "1",
            "median_seconds_per_label": "25 s",  # of 10, 20, 30, 40
            "gold.quality": "100%(2)",  # e1 good = good, e2 bad = bad
            "gold.mcq": "100%(1)",
            "peer.quality": "50%",  # e1: liam 1, lisa 0; e2: liam 0; e3: lisa 1
            "peer.mcq": f"{round(100 * (n - 1) / n)}%",
        },
        liam: {
            "labels.total": "3",
            "median_seconds_per_label": "18 s",  # of 12, 18, 30
            "gold.quality": "50%(2)",  # e1 right, e2 medium ≠ bad
            "gold.mcq": f"{round(100 * (n - 1) / n)}%(1)",
            "peer.quality": "33%",  # e1: lena 1, lisa 0; e2: lena 0
        },
        lisa: {
            "labels.total": "2",
            "labels.mcq": "0",
            "median_seconds_per_label": "1 min 00 s",  # of 50, 70
            "gold.quality": "0%(1)",  # e1 bad ≠ good
            "gold.mcq": "—",
            "peer.quality": "33%",  # e1: lena 0, liam 0; e3: lena 1
        },
    }
    for user, cells in expected.items():
        for col, text in cells.items():
            assert _cell(page, user, col).replace("\n", "") == text, (user.username, col)
    stats = http.get("/api/labelers/stats", headers=admin).json()
    for row in stats["labelers"]:
        assert row["labels_per_hour"] is not None
        shown = _cell(
            page,
            next(u for u in (lena, liam, lisa) if u.id == row["labeler_id"]),
            "labels_per_hour",
        )
        assert shown == f"{row['labels_per_hour']:.1f}"

    # Sorting: most labels first by default; a column click sorts by it, again the other way.
    assert _shown_order(page) == ["lena", "liam", "lisa"]
    median = page.locator("#labelers th[data-col='median_seconds_per_label']")
    median.locator("button").click()
    expect(median).to_have_attribute("aria-sort", "descending")
    assert _shown_order(page) == ["lisa", "lena", "liam"]
    median.locator("button").click()
    expect(median).to_have_attribute("aria-sort", "ascending")
    assert _shown_order(page) == ["liam", "lena", "lisa"]
    page.locator("#labelers th[data-col='labeler'] button").click()
    assert _shown_order(page) == ["lena", "liam", "lisa"]

    # The gold chart: the kind with the most gold labeled (quality), a bar per labeler in
    # the table's order, coloured by band; lisa's 0 % is a bar of no height.
    expect(page.locator("#chart-kind")).to_have_value("quality")
    canvas = page.locator("#gold-chart canvas")
    box = canvas.bounding_box()
    assert box and box["width"] > 200 and box["height"] > 150
    bars = _bars(page)
    assert [b["name"] for b in bars] == ["lena", "liam", "lisa"]
    drawn = {b["name"]: b["rgba"][:3] for b in bars if b["height"] > 2}
    assert drawn == {"lena": [0x1A, 0x7F, 0x37], "liam": [0xC6, 0x28, 0x28]}
    page.select_option("#chart-kind", "mcq")
    assert [b["name"] for b in _bars(page)] == ["lena", "liam"]
    # The scatter: one dot per labeler with a pace and a peer agreement (mcq: two).
    dots = page.evaluate("() => window.dfactoryQc.charts.pace.dots")
    assert sorted(d["name"] for d in dots) == ["lena", "liam"]
    page.select_option("#chart-kind", "quality")
    dots = page.evaluate("() => window.dfactoryQc.charts.pace.dots")
    assert len(dots) == 3
    pace_box = page.locator("#pace-chart canvas").bounding_box()
    assert pace_box and pace_box["width"] > 200
    for dot in dots:  # a dot is drawn where each point is
        rgba = page.evaluate(
            "([x, y]) => Array.from(window.dfactoryQc.charts.pace.plot.ctx"
            ".getImageData(Math.round(x), Math.round(y), 1, 1).data)",
            [dot["x"], dot["y"]],
        )
        assert rgba[:3] == [0x2F, 0x6F, 0xEB], dot

    # A name opens that labeler's recent labels, newest first.
    page.locator(f"#labelers tr[data-labeler='{lena.id}'] a.labeler-link").click()
    expect(page.locator("#recent-card")).to_be_visible()
    expect(page.locator("#recent-title")).to_have_text("Recent labels of lena")
    expect(page.locator("#recent tbody tr[data-kind]")).to_have_count(4)
    assert page.locator("#recent tbody tr[data-kind]").first.get_attribute("data-kind") == "mcq"
    assert page.url.endswith(f"/labelers?labeler={lena.id}")
    page.reload()  # the link holds
    expect(page.locator("#recent tbody tr[data-kind]")).to_have_count(4)
    page.screenshot(path=str(artifacts / "labelers.png"), full_page=True)
    assert errors == []

    # A labeler opening /labelers sees their own row only (and α over everyone).
    mine = log_in(browser, api, "lisa")
    _open_qc(mine, api.url)
    expect(mine.locator("#labelers tbody tr[data-labeler]")).to_have_count(1)
    expect(mine.locator(f"#labelers tr[data-labeler='{lisa.id}']")).to_be_visible()
    expect(mine.locator("#only-mine")).to_be_visible()
    expect(mine.locator("#alpha li[data-kind='quality'] .alpha-value")).to_have_text("0.14")
    assert _cell(mine, lisa, "gold.quality").replace("\n", "") == "0%(1)"
    assert [a.get_attribute("href") for a in mine.locator("#nav a").all()] == [
        "/label",
        "/episodes",
        "/rewards",
        "/leaderboards",
    ]

    # A tutor is told, in a sentence, that the page is not theirs.
    tutor = log_in(browser, api, "tom")
    tutor.goto(f"{api.url}/labelers")
    expect(tutor.locator("#page-error")).to_have_text(
        "this page needs the labeler or supervisor role (your roles: tutor)"
    )
    expect(tutor.locator("#table-card")).to_be_hidden()


def test_an_admin_saves_gold_on_the_episode_page_and_agreement_follows(
    browser: Browser,
    api: ApiServer,
    db: Session,
    settings: Settings,
    http: httpx.Client,
    artifacts: Path,
) -> None:
    tutor = make_user(db, "tutor")
    lena, liam = (make_user(db, "labeler", username=n) for n in ("lena", "liam"))
    admin = bearer(token_for(db, make_user(db, "admin", username="ann")))
    episode_id = recorded_episode(
        db, settings.storage_dir, tutor.id, duration_s=2.0, camera_hz=0
    ).file.episode_id
    for user, quality in ((lena, "good"), (liam, "bad")):
        _label(http, bearer(token_for(db, user)), episode_id, "quality", {"quality": quality})
    # Two quality labels: the target, so the queue offers this episode for quality no more.

    page = log_in(browser, api, "ann")
    errors = _watch_errors(page)
    page.goto(f"{api.url}/label/episode/{episode_id}")
    expect(page.locator("body[data-ready]")).to_be_attached(timeout=20_000)
    gold = page.locator("#gold li")
    expect(gold).to_have_count(4)
    expect(page.locator("#gold li[data-gold='yes']")).to_have_count(0)
    expect(page.locator("#btn-gold")).to_be_enabled()

    # Nothing given yet: S says so and saves nothing.
    page.keyboard.press("s")
    expect(page.locator("#status")).to_contain_text("Nothing to save as gold yet")

    # G (quality good), then S: the quality is gold, the other kinds are not.
    page.keyboard.press("g")
    page.keyboard.press("s")
    expect(page.locator("#status")).to_have_text("Gold saved: Quality.")
    expect(page.locator("#gold li[data-kind='quality']")).to_have_attribute("data-gold", "yes")
    expect(page.locator("#gold li[data-kind='quality']")).to_contain_text("good")
    expect(page.locator("#gold li[data-gold='yes']")).to_have_count(1)
    expect(page.locator("#kinds li[data-kind='quality']")).to_contain_text("★ gold")
    expect(page.locator("#kinds .gold-mark")).to_have_count(1)
    page.screenshot(path=str(artifacts / "label-episode-gold.png"))
    qc = log_in(browser, api, "ann")
    _open_qc(qc, api.url)
    assert _cell(qc, lena, "gold.quality").replace("\n", "") == "100%(1)"
    assert _cell(qc, liam, "gold.quality").replace("\n", "") == "0%(1)"

    # The admin changes their mind: B then the button; the previous gold is replaced.
    page.keyboard.press("b")
    page.click("#btn-gold")
    expect(page.locator("#status")).to_have_text(
        "Gold saved: Quality, replacing the previous gold."
    )
    expect(page.locator("#gold li[data-kind='quality']")).to_contain_text("bad")
    qc.reload()
    expect(qc.locator("body[data-ready]")).to_be_attached()
    assert _cell(qc, lena, "gold.quality").replace("\n", "") == "0%(1)"
    assert _cell(qc, liam, "gold.quality").replace("\n", "") == "100%(1)"

    # Removed, the episode is gold no more: no gold agreement to show.
    page.locator("#gold li[data-kind='quality'] button.gold-remove").click()
    expect(page.locator("#gold li[data-kind='quality']")).to_have_attribute("data-gold", "no")
    expect(page.locator("#status")).to_have_text("Gold removed: Quality")
    expect(page.locator("#kinds .gold-mark")).to_have_count(0)
    qc.reload()
    expect(qc.locator("body[data-ready]")).to_be_attached()
    assert _cell(qc, lena, "gold.quality") == "—"
    expect(qc.locator("#gold-chart-empty")).to_be_visible()
    # The admin gave no label of their own: gold is not a label.
    labels = http.get(f"/api/labels?kind=quality&episode_id={episode_id}", headers=admin).json()
    assert sorted(label["labeler_id"] for label in labels["items"]) == [lena.id, liam.id]
    assert errors == []
