"""Rubrics: seeded per task, versioned on every admin edit; labels keep their version."""

from __future__ import annotations

import httpx
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.labeling.models import Rubric
from backend.labeling.rubric_catalog import SEED_RUBRICS
from backend.seed import seed_tasks
from sim_fleet.tasks import get_task
from tests.backend.labeling.conftest import Crew
from tests.backend.labeling.support import all_yes, fields, row_counts, rubric
from tests.factories import make_episode
from tests.services import ApiServer


def test_each_built_in_task_has_a_seeded_rubric_per_subtask_and_overall(
    api: ApiServer, http: httpx.Client, crew: Crew
) -> None:
    for task in ("pick_place", "pack_items", "handover"):
        current = rubric(http, crew.tutor.headers, task)
        assert current["version"] == 1 and current["created_by"] is None
        assert current["questions"] == SEED_RUBRICS[task]
        subtasks = get_task(task).subtasks
        asked = [q["subtask"] for q in current["questions"]]
        for index in range(len(subtasks)):
            assert 2 <= asked.count(index) <= 3, (task, subtasks[index])
        assert asked.count(None) >= 3
        catalog = http.get(f"/api/tasks/{task}", headers=crew.tutor.headers).json()
        assert catalog["rubric"] == current["questions"]


def test_seeding_again_adds_no_version(db: Session) -> None:
    before = sorted(db.execute(select(Rubric.task_id, Rubric.version)).all())
    seed_tasks(db)
    db.commit()
    assert sorted(db.execute(select(Rubric.task_id, Rubric.version)).all()) == before
    assert len(before) == 3


def test_an_admin_edit_is_a_new_version_and_old_labels_keep_theirs(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    episode = make_episode(db).id
    me = crew.labeler.headers
    v1 = rubric(http, me)
    old = http.post(
        f"/api/episodes/{episode}/labels/mcq",
        headers=me,
        json={"rubric_id": v1["id"], "answers": all_yes(v1)},
    )
    assert old.status_code == 201
    questions = [
        {"key": "in_tote", "text": "Did the object end up in the tote?", "weight": 3, "subtask": 2},
        {"key": "smooth", "text": "Was the motion smooth?", "weight": 1},
    ]
    created = http.post(
        "/api/tasks/pick_place/rubric", headers=crew.admin.headers, json={"questions": questions}
    )
    assert created.status_code == 201, created.text
    v2 = created.json()
    assert (v2["version"], v2["created_by"]) == (2, crew.admin.id)
    assert v2["questions"][1] == {**questions[1], "weight": 1.0, "subtask": None}
    assert rubric(http, me)["id"] == v2["id"]

    listed = http.get("/api/rubrics", params={"task": "pick_place"}, headers=me).json()
    assert [r["version"] for r in listed["items"]] == [2, 1] and listed["total"] == 2
    assert http.get(f"/api/rubrics/{v1['id']}", headers=me).json() == v1

    labels = http.get(f"/api/episodes/{episode}/labels", headers=me).json()
    [kept] = labels["mcq"]
    assert kept["payload"]["rubric_version"] == 1
    assert kept["payload"]["answers"] == all_yes(v1)
    # Answering v2 replaces the label; v2's keys are what it must answer.
    wrong = http.post(
        f"/api/episodes/{episode}/labels/mcq",
        headers=me,
        json={"rubric_id": v2["id"], "answers": all_yes(v1)},
    )
    assert wrong.status_code == 422
    new = http.post(
        f"/api/episodes/{episode}/labels/mcq",
        headers=me,
        json={"rubric_id": v2["id"], "answers": {"in_tote": True, "smooth": False}},
    )
    assert new.status_code == 201
    assert new.json()["payload"]["score"] == 7.5 and new.json()["payload"]["rubric_version"] == 2


def test_a_bad_rubric_gets_a_422_naming_the_field_and_adds_no_version(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    ok = {"key": "a", "text": "A?", "weight": 1}
    cases = [
        ({"questions": [ok, ok]}, "body.questions"),
        ({"questions": [{**ok, "subtask": 3}]}, "body.questions.0.subtask"),
        ({"questions": [{**ok, "weight": 0}]}, "body.questions.0.weight"),
        ({"questions": [{**ok, "key": "Has Spaces"}]}, "body.questions.0.key"),
        ({"questions": [{**ok, "text": ""}]}, "body.questions.0.text"),
        ({"questions": []}, "body.questions"),
    ]
    before = row_counts(db)
    for body, field in cases:
        res = http.post("/api/tasks/pick_place/rubric", headers=crew.admin.headers, json=body)
        assert field in fields(res), (body, res.text)
    assert row_counts(db) == before
    unknown = http.post(
        "/api/tasks/juggling/rubric", headers=crew.admin.headers, json={"questions": [ok]}
    )
    assert unknown.status_code == 404
    assert (
        http.get(
            "/api/rubrics", params={"task": "juggling"}, headers=crew.admin.headers
        ).status_code
        == 404
    )
    assert (
        http.post(
            "/api/tasks/pick_place/rubric", headers=crew.labeler.headers, json={"questions": [ok]}
        ).status_code
        == 403
    )
