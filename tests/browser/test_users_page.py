"""The /users page and the robots page's admin controls in Chromium: what an admin does
there is what the API then shows; bad input reads as the API's own message and changes
nothing; anyone else is refused."""

from __future__ import annotations

import httpx
import pytest
import redis
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from sim_fleet import bus
from tests.browser.helpers import log_in
from tests.factories import PASSWORD, bearer, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.browser


def _users_page(browser: Browser, api: ApiServer, username: str, errors: list[str]) -> Page:
    """/users signed in as ``username``, once its list has loaded; the page's uncaught
    errors go to ``errors``."""
    page = log_in(browser, api, username)
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"{api.url}/users")
    page.locator("body[data-ready]").wait_for()
    return page


def _confirm(page: Page) -> None:
    dialog = page.locator("dialog#confirm")
    expect(dialog).to_be_visible()
    dialog.locator("#confirm-ok").click()
    expect(dialog).to_be_hidden()


def _create(page: Page, username: str, password: str, *roles: str) -> None:
    form = page.locator("#create")
    form.locator("input[name=username]").fill(username)
    form.locator("input[name=password]").fill(password)
    for role in ("tutor", "labeler", "supervisor", "admin"):
        form.locator(f"input[value={role}]").set_checked(role in roles)
    form.locator("button[type=submit]").click()


def test_an_admin_creates_a_user_changes_their_roles_and_deactivates_them(
    api: ApiServer, http: httpx.Client, db: Session, browser: Browser
) -> None:
    make_user(db, "admin", username="ada")
    admin = bearer(token_for(db, make_user(db, "admin")))
    users_before = http.get("/api/users", headers=admin).json()["total"]
    errors: list[str] = []
    page = _users_page(browser, api, "ada", errors)
    expect(page.locator("#users tbody tr[data-user]")).to_have_count(users_before)

    # Bad input: the page says what the API refused, and nobody is created.
    for username, password, field in (
        ("no spaces", PASSWORD, "username"),
        ("lena", "short", "password"),
    ):
        refused = http.post(
            "/api/users",
            headers=admin,
            json={"username": username, "password": password, "roles": ["tutor"]},
        )
        assert refused.status_code == 422
        reason = next(
            f["message"] for f in refused.json()["error"]["detail"] if f["field"] == f"body.{field}"
        )
        _create(page, username, password, "tutor")
        expect(page.locator("#create-error")).to_have_text(f"{field}: {reason}")
    _create(page, "lena", PASSWORD)  # no role ticked
    expect(page.locator("#create-error")).to_contain_text("roles: ")
    assert http.get("/api/users", headers=admin).json()["total"] == users_before

    _create(page, "lena", PASSWORD, "tutor")
    expect(page.locator("#create-done")).to_have_text("Created lena (tutor).")
    expect(page.locator("#create-error")).to_have_text("")
    row = page.locator("#users tr[data-username=lena]")
    expect(row).to_contain_text("tutor")
    lena_id = int(row.get_attribute("data-user") or 0)
    assert http.get(f"/api/users/{lena_id}", headers=admin).json()["roles"] == ["tutor"]
    _create(page, "lena", PASSWORD, "tutor")
    expect(page.locator("#create-error")).to_have_text("username 'lena' is taken")

    # The new user is open in the panel: give her the labeler role.
    expect(page.locator("#detail-title")).to_have_text("lena")
    page.locator("#edit-roles input[value=labeler]").check()
    page.locator("#btn-save").click()
    expect(page.locator("#detail-done")).to_have_text("Saved: lena has tutor, labeler.")
    assert http.get(f"/api/users/{lena_id}", headers=admin).json()["roles"] == ["labeler", "tutor"]
    expect(row.locator("td.roles")).to_have_text("labelertutor")

    # The filter narrows the table; deactivation asks first, then she can no longer sign in.
    page.fill("#filter", "labeler")
    expect(page.locator("#users tbody tr[data-user]")).to_have_count(1)
    page.fill("#filter", "")
    page.locator("#btn-active").click()
    page.locator("dialog#confirm button[value=cancel]").click()
    assert http.get(f"/api/users/{lena_id}", headers=admin).json()["is_active"] is True
    page.locator("#btn-active").click()
    _confirm(page)
    expect(page.locator("#detail-state")).to_have_text("deactivated")
    expect(row).to_contain_text("deactivated")
    assert http.get(f"/api/users/{lena_id}", headers=admin).json()["is_active"] is False
    signed_in = http.post("/api/auth/login", json={"username": "lena", "password": PASSWORD})
    assert signed_in.status_code == 401

    # An admin cannot lock themselves out from here.
    page.locator("#users tr[data-username=ada] button").click()
    expect(page.locator("#detail-title")).to_have_text("ada (you)")
    expect(page.locator("#btn-active")).to_be_disabled()
    expect(page.locator("#edit-roles input[value=admin]")).to_be_disabled()
    assert errors == []


def test_an_admin_revokes_a_users_token_and_sees_a_new_one_of_their_own_once(
    api: ApiServer, http: httpx.Client, db: Session, browser: Browser
) -> None:
    make_user(db, "admin", username="ada")
    tom = make_user(db, "tutor", username="tom")
    raw = token_for(db, tom)
    assert http.get("/api/auth/me", headers=bearer(raw)).status_code == 200
    errors: list[str] = []
    page = _users_page(browser, api, "ada", errors)

    page.locator("#users tr[data-username=tom] button").click()
    token_row = page.locator("#tokens tbody tr[data-token]")
    expect(token_row).to_have_count(1)
    expect(token_row.locator(".badge")).to_have_text("active")
    token_row.locator("button").click()
    _confirm(page)
    expect(token_row.locator(".badge")).to_have_text("revoked")
    expect(token_row.locator("button")).to_have_count(0)
    assert http.get("/api/auth/me", headers=bearer(raw)).status_code == 401

    page.locator("#users tr[data-username=ada] button").click()
    expect(page.locator("#detail-title")).to_have_text("ada (you)")
    page.fill("#token input[name=name]", "prometheus")
    page.locator("#token button[type=submit]").click()
    expect(page.locator("#token-secret")).to_be_visible()
    secret = page.locator("#token-value").text_content() or ""
    me = http.get("/api/auth/me", headers=bearer(secret))
    assert me.status_code == 200 and me.json()["username"] == "ada"
    mine = page.locator("#tokens tbody tr[data-token]")
    expect(mine).to_have_count(1)
    expect(mine).to_contain_text("prometheus")
    assert secret not in (mine.text_content() or "")

    # Shown once: opening anyone else forgets it.
    page.locator("#users tr[data-username=tom] button").click()
    expect(page.locator("#token-secret")).to_be_hidden()
    assert page.locator("#token-value").text_content() == ""
    assert errors == []


def test_a_tutor_is_told_users_are_for_admins(
    api: ApiServer, db: Session, browser: Browser
) -> None:
    make_user(db, "tutor", username="tom")
    page = log_in(browser, api, "tom")
    page.goto(f"{api.url}/users")
    expect(page.locator("#refused")).to_have_text(
        "Users are managed by admins (your roles: tutor)."
    )
    expect(page.locator("#users-page")).to_be_hidden()
    expect(page.locator("#nav a[href='/users']")).to_have_count(0)


def test_an_admin_puts_a_robot_into_maintenance_and_chooses_its_tasks(
    api: ApiServer, http: httpx.Client, db: Session, redis_client: redis.Redis, browser: Browser
) -> None:
    robot_id = "s00-r000"
    redis_client.hset(bus.ROBOTS_KEY, robot_id, bus.encode_registry_entry(0, "idle", None))
    make_user(db, "admin", username="ada")
    admin = bearer(token_for(db, make_user(db, "admin")))
    page = log_in(browser, api, "ada")
    page.goto(f"{api.url}/robots")
    row = page.locator(f"#robots tr[data-robot='{robot_id}']")

    row.locator("button[data-action=maintenance]").click()
    expect(row.locator(".badge.maintenance")).to_be_visible()
    assert http.get(f"/api/robots/{robot_id}", headers=admin).json()["maintenance"] is True

    row.locator("button[data-action=tasks]").click()
    dialog = page.locator("#tasks-dialog")
    expect(dialog).to_be_visible()
    dialog.locator("input[value=pick_place]").check()
    dialog.locator("button[type=submit]").click()
    expect(dialog).to_be_hidden()
    expect(row.locator("button[data-action=tasks]")).to_have_text("pick_place")
    robot = http.get(f"/api/robots/{robot_id}", headers=admin).json()
    assert robot["allowed_tasks"] == ["pick_place"]

    row.locator("button[data-action=maintenance]").click()
    expect(row.locator(".badge.maintenance")).to_have_count(0)
    assert http.get(f"/api/robots/{robot_id}", headers=admin).json()["maintenance"] is False

    # Supervisors see the robot's maintenance, not the switches.
    make_user(db, "supervisor", username="sue")
    supervisor = log_in(browser, api, "sue")
    supervisor.goto(f"{api.url}/robots")
    expect(supervisor.locator(f"#robots tr[data-robot='{robot_id}']")).to_be_visible()
    expect(supervisor.locator("#robots button[data-action]")).to_have_count(0)
    expect(supervisor.locator("#robots th.admin-only").first).to_be_hidden()
