"""The /policies page: the registry, one policy's loss curve and evaluations, the live loss
of a running train job, retiring and starting a train job (admin)."""

from __future__ import annotations

import uuid
from typing import Any

import pytest
from playwright.sync_api import Browser, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.db import utcnow
from backend.jobs.models import Job, JobKind, JobStatus
from backend.policies import repository
from tests.backend.policies.support import evaluation_result, make_dataset, make_policy
from tests.browser.helpers import log_in
from tests.factories import make_user
from tests.services import ApiServer

pytestmark = pytest.mark.browser


def test_a_supervisor_reads_policies_and_an_admin_retires_and_trains(
    api: ApiServer, db: Session, settings: Settings, browser: Browser
) -> None:
    make_user(db, "supervisor", username="sue")
    make_user(db, "admin", username="ann")
    dataset = make_dataset(db)
    old = make_policy(db, settings, dataset=dataset)
    new = make_policy(db, settings, head="flow", dataset=dataset)
    repository.record_evaluation(db, new.id, None, evaluation_result(3))
    repository.record_evaluation(db, new.id, None, evaluation_result(8))
    history = [{"epoch": 1, "step": 10, "train_loss": 2.0, "val_loss": 2.5}]
    db.add(
        Job(
            id=str(uuid.uuid4()),
            kind=JobKind.train,
            status=JobStatus.running,
            params={"name": "pick_place chunk bc 500 steps"},
            progress=0.02,
            message="step 10/500, epoch 1",
            result={"history": history},
            created_at=utcnow(),
            heartbeat_at=utcnow(),
        )
    )
    db.commit()

    page = log_in(browser, api, "sue")
    page.goto(f"{api.url}/policies")
    rows = page.locator("#policies tbody tr")
    expect(rows).to_have_count(2)
    expect(rows.first).to_contain_text("80 %")
    expect(page.locator("#running-facts")).to_contain_text("step 10/500")
    expect(page.locator("#running-loss canvas")).to_have_count(1)
    expect(page.locator("#train-card")).to_be_hidden()

    rows.first.click()
    expect(page.locator("#detail-title")).to_have_text(new.name)
    expect(page.locator("#evaluations tbody tr")).to_have_count(2)
    expect(page.locator("#config")).to_contain_text('"head": "flow"')
    expect(page.locator("#compare")).to_have_count(1)
    assert page.locator("#download").get_attribute("href") == f"/api/policies/{new.id}/download"
    expect(page.locator("#loss canvas")).to_have_count(1)
    expect(page.locator("#success canvas")).to_have_count(1)
    expect(page.locator("#retire")).to_be_hidden()

    admin = log_in(browser, api, "ann")
    admin.goto(f"{api.url}/policies?policy={old.id}")
    expect(admin.locator("#detail-title")).to_have_text(old.name)
    expect(admin.locator("#success-empty")).to_contain_text("Not evaluated yet")
    admin.locator("#retire").click()
    expect(admin.locator(f"#policies tr[data-id='{old.id}']")).to_contain_text("retired")
    expect(admin.locator("#retire")).to_be_hidden()

    admin.locator("#train-form input[name=steps]").fill("300")
    admin.locator("#train-form button").click()
    expect(admin.locator("#train-status")).to_contain_text("queued: pick_place chunk bc 300 steps")


def test_policies_compare_side_by_side_with_intervals_and_subtasks(
    api: ApiServer, db: Session, settings: Settings, browser: Browser
) -> None:
    make_user(db, "supervisor", username="sid")
    dataset = make_dataset(db)
    weak = make_policy(db, settings, dataset=dataset)
    strong = make_policy(db, settings, head="flow", dataset=dataset)
    untried = make_policy(db, settings, dataset=dataset)
    repository.record_evaluation(db, weak.id, None, evaluation_result(3))
    repository.record_evaluation(db, strong.id, None, evaluation_result(8))

    db.commit()  # record_evaluation writes in the caller's transaction

    page = log_in(browser, api, "sid")
    page.goto(f"{api.url}/policies")
    compare = page.locator("#compare")
    # By default the evaluated policies are compared: one row each, their rates and intervals.
    expect(compare.locator(".compare-table tbody tr")).to_have_count(2)
    strong_row = compare.locator(f".compare-table tr[data-policy='{strong.id}']")
    expect(strong_row).to_contain_text("8 / 10")
    expect(strong_row).to_contain_text("80%")
    expect(strong_row).to_contain_text("60% – 100%")
    expect(compare.locator(f".compare-table tr[data-policy='{weak.id}']")).to_contain_text("30%")
    expect(compare.locator(".compare-table thead")).to_contain_text("place")
    expect(compare.locator("#compare-success canvas")).to_have_count(1)
    expect(compare.locator("#compare-subtasks canvas")).to_have_count(1)

    # Ticking a policy never evaluated adds its row, saying so.
    compare.locator(f"input[value='{untried.id}']").check()
    expect(compare.locator(".compare-table tbody tr")).to_have_count(3)
    untried_row = compare.locator(f".compare-table tr[data-policy='{untried.id}']")
    expect(untried_row).to_contain_text("not evaluated")
    compare.locator(f"input[value='{weak.id}']").uncheck()
    expect(compare.locator(".compare-table tbody tr")).to_have_count(2)

    # Ticked back, then the untried one unticked before the first answer came: the table
    # ends with the last choice, whichever answer arrives last.
    held: list[Any] = []
    page.route(
        lambda url: "/compare?" in url and url.count("%2C") + url.count(",") == 2, held.append
    )
    compare.locator(f"input[value='{weak.id}']").check()
    compare.locator(f"input[value='{untried.id}']").uncheck()
    expect(compare.locator(".compare-table tbody tr")).to_have_count(2)
    expect(compare.locator(f".compare-table tr[data-policy='{weak.id}']")).to_be_visible()
    assert len(held) == 1
    with page.expect_response(lambda r: "/compare?" in r.url):
        held[0].continue_()
    page.evaluate("() => new Promise((resolve) => setTimeout(resolve, 200))")
    expect(compare.locator(".compare-table tbody tr")).to_have_count(2)
    expect(untried_row).to_have_count(0)
