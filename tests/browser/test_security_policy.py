"""Every page works under its Content-Security-Policy: Chromium reports no violation.

Real API, Redis, fleet shard and viewer process; each role walks its pages, the 3D view in
its frame included, and the API reference renders from the vendored bundles.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from urllib.parse import urlsplit

import pytest
from playwright.sync_api import Browser, BrowserContext, ConsoleMessage, Page, Response, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from tests.backend.replay.episodes import recorded_episode
from tests.factories import PASSWORD, make_user
from tests.services import ApiServer

pytestmark = pytest.mark.browser

# Runs in every document and frame before the page's own scripts (a CSP cannot block it).
RECORD_VIOLATIONS = """
window.__cspViolations = [];
document.addEventListener('securitypolicyviolation', (e) => {
  window.__cspViolations.push(
    `${location.pathname}: ${e.effectiveDirective} blocked ${e.blockedURI || 'inline'}`);
});
"""


# Refused on purpose: ReDoc's "powered by" logo from its CDN (the reference works offline).
REFUSED_ON_PURPOSE = ("https://cdn.redoc.ly/",)


class PolicyWatch:
    """Collects what Chromium refused, and the policy each page and frame arrived with."""

    def __init__(self) -> None:
        self.console: list[str] = []
        self.policies: dict[str, str | None] = {}

    def attach(self, context: BrowserContext) -> None:
        context.add_init_script(RECORD_VIOLATIONS)
        context.on("console", self._on_console)
        context.on("response", self._on_response)

    def _on_console(self, message: ConsoleMessage) -> None:
        if "Content Security Policy" in message.text or "Refused to" in message.text:
            self.console.append(message.text)

    def _on_response(self, response: Response) -> None:
        if response.request.resource_type == "document":
            path = urlsplit(response.url).path
            self.policies[path] = response.headers.get("content-security-policy")

    def violations(self, page: Page) -> list[str]:
        reported: list[str] = []
        for frame in page.frames:
            reported += frame.evaluate("window.__cspViolations || []")
        found = reported + self.console
        self.console = []
        return [v for v in found if not any(url in v for url in REFUSED_ON_PURPOSE)]


@pytest.fixture()
def watch(browser: Browser) -> Iterator[tuple[PolicyWatch, BrowserContext]]:
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    policy_watch = PolicyWatch()
    policy_watch.attach(context)
    yield policy_watch, context
    context.close()


def _sign_in(context: BrowserContext, api: ApiServer, username: str) -> Page:
    page = context.new_page()
    page.goto(f"{api.url}/")
    page.fill("input[name=username]", username)
    page.fill("input[name=password]", PASSWORD)
    page.click("button[type=submit]")
    return page


def test_every_page_works_under_its_policy(
    api: ApiServer,
    db: Session,
    settings: Settings,
    fleet: subprocess.Popen[bytes],
    viewer: str,
    browser: Browser,
    watch: tuple[PolicyWatch, BrowserContext],
) -> None:
    policies, context = watch
    make_user(db, "tutor", username="ada")
    make_user(db, "supervisor", username="sue")
    make_user(db, "admin", username="root")
    make_user(db, "labeler", username="lou")
    seen: list[str] = []

    # A tutor: sign in, the tutor home (tasks, queue), the teleop page and its 3D view.
    tutor = _sign_in(context, api, "ada")
    tutor.wait_for_url("**/tutor")
    expect(tutor.locator("#task-select option")).not_to_have_count(1)  # the tasks arrived
    tutor.click("#btn-join")
    expect(tutor.locator("#robot-name")).to_have_text("s00-r000", timeout=10_000)
    tutor.click("#open-teleop")
    tutor.wait_for_url("**/teleop")
    view = tutor.frame_locator("#viewer")
    expect(view.get_by_text("s00-r000")).to_be_visible(timeout=20_000)
    expect(view.get_by_text("driving")).to_be_visible()
    tutor.wait_for_function("window.teleop && window.teleop.socketOpen")
    seen += policies.violations(tutor)
    tutor.close()
    context.clear_cookies()

    # A supervisor: the fleet and a read-only view of one robot.
    supervisor = _sign_in(context, api, "sue")
    supervisor.wait_for_url("**/robots")
    supervisor.click("a[href='/robots/s00-r000']")
    supervisor.wait_for_url("**/robots/s00-r000")
    view = supervisor.frame_locator("#viewer")
    expect(view.get_by_text("read-only view")).to_be_visible(timeout=20_000)
    expect(supervisor.locator("#robot-state")).not_to_have_text("—")
    seen += policies.violations(supervisor)
    # Quality control: the labeler table and its charts (uPlot, vendored).
    supervisor.click("#nav a[href='/labelers']")
    expect(supervisor.locator("body[data-ready]")).to_be_attached()
    expect(supervisor.locator("#alpha li")).to_have_count(5)
    seen += policies.violations(supervisor)
    # Rewards and leaderboards: their tables, sparklines and charts (uPlot).
    for path in ("/rewards", "/leaderboards"):
        supervisor.click(f"#nav a[href='{path}']")
        supervisor.wait_for_url(f"**{path}*")
        expect(supervisor.locator("body[data-ready]")).to_be_attached()
        seen += policies.violations(supervisor)
    supervisor.close()
    context.clear_cookies()

    # A labeler: the labeling home, the episode list, then an episode's replay (3D,
    # timeline, camera) from it.
    labeler = _sign_in(context, api, "lou")
    labeler.wait_for_url("**/label")
    expect(labeler.locator("#queue[data-ready]")).to_be_attached()
    labeler.goto(f"{api.url}/episodes")
    expect(labeler.locator("#episodes tbody")).to_contain_text("No episodes match.")
    episode_id = recorded_episode(db, settings.storage_dir, None, duration_s=1.0).file.episode_id
    labeler.reload()
    labeler.click(f"tr[data-episode='{episode_id}'] a.replay-link")
    labeler.wait_for_function("() => window.dfactoryReplay?.player.timing.firstFrameMs > 0")
    expect(labeler.locator("#camera")).to_have_attribute("data-camera-frame", "0")
    seen += policies.violations(labeler)
    labeler.close()
    context.clear_cookies()

    # The API reference, both renderings, from the vendored bundles.
    reader = _sign_in(context, api, "root")
    reader.wait_for_url("**/tutor")  # admins pass every role: their first stop is the tutor's
    reader.goto(f"{api.url}/docs")
    expect(reader.locator(".swagger-ui .info .title")).to_contain_text("dfactory")
    expect(reader.locator(".opblock-summary-path").first).to_be_visible()
    seen += policies.violations(reader)
    reader.goto(f"{api.url}/redoc")
    expect(reader.locator("h1").first).to_contain_text("dfactory", timeout=20_000)
    expect(reader.get_by_text("/api/health").first).to_be_attached()
    seen += policies.violations(reader)

    assert seen == [], "Chromium refused parts of the pages:\n" + "\n".join(seen)
    expected = {"/", "/tutor", "/teleop", "/viewer/s00-r000/", "/robots", "/robots/s00-r000"}
    expected |= {"/label", "/episodes", f"/episodes/{episode_id}/replay", "/docs", "/redoc"}
    expected |= {"/labelers", "/rewards", "/leaderboards"}
    missing = {path for path in expected if not policies.policies.get(path)}
    assert missing == set(), "pages served without a Content-Security-Policy"
