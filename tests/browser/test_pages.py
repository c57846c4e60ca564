"""What a new user meets on the pages: the API reference offline, a landing page per role,
errors as sentences, the tutor page for non-tutors, whose episodes "My episodes" lists and how
an outcome the simulator disagrees with reads. API and Redis only: no fleet."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from playwright.sync_api import Browser, Page, Route, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from tests.browser.helpers import VIEWPORT, log_in, record_episode
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser
PAGES = (
    "/",
    "/tutor",
    "/teleop",
    "/robots",
    "/robots/s00-r000",
    "/episodes",
    "/labelers",
    "/leaderboards",
    "/rewards",
    "/policies",
    "/supervise",
    "/admin",
    "/users",
    "/docs",
    "/redoc",
)


def _offline_page(browser: Browser, blocked: list[str]) -> Page:
    """A page whose requests to anything but the local server fail, as on a closed network."""
    context = browser.new_context(viewport=VIEWPORT)

    def only_local(route: Route) -> None:
        if urlsplit(route.request.url).hostname in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort()

    context.route("**/*", only_local)
    return context.new_page()


def test_the_api_reference_renders_with_no_network_beyond_the_server(
    api: ApiServer, browser: Browser
) -> None:
    blocked: list[str] = []
    page = _offline_page(browser, blocked)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)

    page.goto(f"{api.url}/docs")
    health = page.locator(".opblock-summary-path[data-path='/api/health']")
    expect(health).to_be_visible(timeout=20_000)
    health.click()  # an operation opens, with its "Try it out"
    expect(page.get_by_role("button", name="Try it out").first).to_be_visible()

    page.goto(f"{api.url}/redoc")
    expect(page.locator("h1")).to_contain_text("dfactory", timeout=20_000)
    expect(page.get_by_text("/api/health").first).to_be_attached()
    assert blocked == [], f"the reference reached beyond the server: {blocked}"
    # ReDoc's sidebar credit is an <img> from its CDN, hidden when it fails to load; the
    # Content-Security-Policy refuses it before any request is made.
    assert [e for e in errors if "cdn.redoc.ly/redoc/logo-mini.svg" not in e] == []


def test_every_page_has_the_site_icon(api: ApiServer, browser: Browser) -> None:
    page = browser.new_page()
    for path in PAGES:
        # Signed-out pages send the browser to sign in once their script runs: read each
        # page as served, parsed by the browser, so no redirect races the check.
        html = page.request.get(f"{api.url}{path}").text()
        page.set_content(html)
        href = page.locator("link[rel=icon]").get_attribute("href")
        assert href, f"{path} links no icon"
        icon = page.request.get(f"{api.url}{href}")
        assert icon.ok and icon.headers["content-type"].startswith("image/svg+xml"), path
    legacy = page.request.get(f"{api.url}/favicon.ico")
    assert legacy.ok and b"<svg" in legacy.body()


def _links(page: Page) -> list[str]:
    page.goto(page.url.split("/", 3)[0] + "//" + page.url.split("/", 3)[2] + "/")
    expect(page.locator("#home-panel")).to_be_visible()
    return [a.get_attribute("href") or "" for a in page.locator("#home-links a").all()]


def test_each_role_lands_where_it_can_work_and_the_landing_page_links_it_all(
    api: ApiServer, db: Session, browser: Browser
) -> None:
    make_user(db, "labeler", username="lou")
    make_user(db, "supervisor", username="sue")
    make_user(db, "admin", username="ann")
    make_user(db, username="nora")  # no role yet

    labeler = log_in(browser, api, "lou")
    labeler.wait_for_url("**/label")
    expect(labeler.locator("#queue-card h2")).to_have_text("What to label")
    labeler.goto(f"{api.url}/episodes")
    expect(labeler.locator("#episodes-title")).to_have_text("Episodes")
    expect(labeler.locator("#episodes tbody")).to_contain_text("No episodes match.")
    assert _links(labeler) == ["/label", "/episodes", "/rewards", "/leaderboards"]
    nav = [a.get_attribute("href") for a in labeler.locator("#nav a").all()]
    assert nav == ["/label", "/episodes", "/rewards", "/leaderboards"]
    # The header names the user and their role; many roles are counted, listed on hover.
    expect(labeler.locator("#who")).to_contain_text("lou · labeler")
    make_user(db, "tutor", "labeler", "supervisor", "admin", username="max")
    everyone = log_in(browser, api, "max")
    expect(everyone.locator("#who")).to_contain_text("max · 4 roles")
    expect(everyone.locator("#who")).to_have_attribute(
        "title", "roles: admin, labeler, supervisor, tutor"
    )

    supervisor = log_in(browser, api, "sue")
    supervisor.wait_for_url("**/robots")
    assert _links(supervisor) == [
        "/robots",
        "/episodes",
        "/labelers",
        "/rewards",
        "/leaderboards",
        "/policies",
        "/supervise",
    ]

    admin = log_in(browser, api, "ann")
    assert _links(admin) == [
        "/tutor",
        "/teleop",
        "/robots",
        "/label",
        "/episodes",
        "/labelers",
        "/rewards",
        "/leaderboards",
        "/policies",
        "/supervise",
        "/admin",
        "/users",
        "/docs",
    ]

    nobody = log_in(browser, api, "nora")
    assert _links(nobody) == []
    expect(nobody.locator("#home-none")).to_be_visible()


def test_a_refusal_reads_as_a_sentence_on_the_page_and_in_the_api(
    api: ApiServer, db: Session, browser: Browser, http: httpx.Client
) -> None:
    tutor = make_user(db, "tutor", username="ada")
    refused = http.get("/api/robots", headers=bearer(token_for(db, tutor)))
    assert refused.status_code == 403
    assert refused.json()["error"]["message"] == (
        "this page needs the supervisor role (your roles: tutor)"
    )

    page = log_in(browser, api, "ada")
    page.goto(f"{api.url}/robots")
    error = page.locator("#robots-error")
    expect(error).to_have_text("this page needs the supervisor role (your roles: tutor)")
    for raw in ("[", "{", "'"):
        assert raw not in (error.text_content() or "")


def test_the_tutor_page_tells_a_non_tutor_what_they_can_open_instead(
    api: ApiServer, db: Session, browser: Browser
) -> None:
    make_user(db, "supervisor", username="sue")
    page = log_in(browser, api, "sue")
    page.goto(f"{api.url}/tutor")
    expect(page.locator("#not-tutor")).to_be_visible()
    expect(page.locator("#not-tutor")).to_contain_text("Tutor home is for tutors")
    expect(page.locator("#not-tutor-links a[href='/robots']")).to_be_visible()
    for hidden in ("#join-form", "#btn-join", "#queue-card", "#robot-card", "#episodes-card"):
        expect(page.locator(hidden)).to_be_hidden()


def test_my_episodes_lists_only_mine_and_an_undetected_success_reads_as_disputed(
    api: ApiServer, db: Session, settings: Settings, browser: Browser
) -> None:
    ada = make_user(db, "tutor", username="ada")
    ann = make_user(db, "admin", username="ann")
    make_user(db, "labeler", username="lou")
    storage = Path(settings.storage_dir)
    disputed = record_episode(db, storage, ada.id, "success", success_detected=False)
    agreed = record_episode(db, storage, ada.id, "success", success_detected=True)
    mine = record_episode(db, storage, ann.id, "failure", success_detected=False)

    admin = log_in(browser, api, "ann")
    admin.goto(f"{api.url}/tutor")
    rows = admin.locator("#episodes tbody tr[data-episode]")
    expect(rows).to_have_count(1)
    assert rows.first.get_attribute("data-episode") == mine
    expect(admin.locator("#episodes-total")).to_have_text("1 in all")

    tutor = log_in(browser, api, "ada")
    tutor.wait_for_url("**/tutor")
    expect(tutor.locator("#episodes tbody tr[data-episode]")).to_have_count(2)
    badge = tutor.locator(f"tr[data-episode='{disputed}'] .badge")
    expect(badge).to_have_text("success (tutor) · not detected")
    expect(badge).to_have_class("badge disputed")
    expect(tutor.locator(f"tr[data-episode='{agreed}'] .badge")).to_have_class("badge success")

    # Labelers see everyone's episodes on the Episodes page, with the same reading.
    labeler = log_in(browser, api, "lou")
    labeler.wait_for_url("**/label")
    labeler.goto(f"{api.url}/episodes")
    expect(labeler.locator("#episodes tbody tr[data-episode]")).to_have_count(3)
    expect(labeler.locator(f"tr[data-episode='{disputed}'] .badge")).to_have_class("badge disputed")
    # ... blind to who recorded them; an admin reads the tutor's name there.
    tutor_cell = f"tr[data-episode='{disputed}'] td:nth-child(4)"
    expect(labeler.locator(tutor_cell)).to_have_text(f"#{ada.id}")
    admin.goto(f"{api.url}/episodes")
    expect(admin.locator(tutor_cell)).to_have_text("ada")
