"""Gold labels and GET /api/labelers/stats: agreement with gold and between labelers."""

from __future__ import annotations

import httpx
import pytest
from sqlalchemy.orm import Session

from tests.backend.labeling.conftest import Crew
from tests.backend.labeling.support import all_yes, fields, row_counts, rubric
from tests.factories import make_episode
from tests.services import ApiServer


def _stats(http: httpx.Client, headers: dict[str, str], **params: str) -> dict:
    res = http.get("/api/labelers/stats", params=params, headers=headers)
    assert res.status_code == 200, res.text
    return dict(res.json())


def _row(stats: dict, labeler_id: int) -> dict:
    [row] = [r for r in stats["labelers"] if r["labeler_id"] == labeler_id]
    return dict(row)


def test_gold_agreement_per_labeler_and_kind(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    a, b, c = (make_episode(db).id for _ in range(3))
    admin, me, them = crew.admin.headers, crew.labeler.headers, crew.other_labeler.headers
    questions = rubric(http, me)
    expected = all_yes(questions) | {"released_low": False, "efficient_path": False}
    golds = [
        (a, {"kind": "quality", "expected": {"quality": "good"}}),
        (b, {"kind": "quality", "expected": {"quality": "bad"}}),
        (a, {"kind": "mcq", "expected": {"rubric_id": questions["id"], "answers": expected}}),
        (a, {"kind": "thumbs", "expected": {"events": [{"t_s": 4.0, "up": False}]}}),
    ]
    for episode, body in golds:
        res = http.post(f"/api/episodes/{episode}/gold", headers=admin, json=body)
        assert res.status_code == 201, res.text
    # Setting it again replaces it.
    http.post(
        f"/api/episodes/{b}/gold",
        headers=admin,
        json={"kind": "quality", "expected": {"quality": "medium"}},
    )
    gold = http.get(f"/api/episodes/{b}/gold", headers=crew.supervisor.headers).json()
    assert [(g["kind"], g["expected"]) for g in gold["items"]] == [
        ("quality", {"quality": "medium"})
    ]
    assert http.get(f"/api/episodes/{b}/gold", headers=me).status_code == 403

    def label(who: dict[str, str], episode: str, kind: str, body: dict) -> None:
        res = http.post(f"/api/episodes/{episode}/labels/{kind}", headers=who, json=body)
        assert res.status_code == 201, res.text

    label(me, a, "quality", {"quality": "good", "seconds_spent": 10})
    label(me, b, "quality", {"quality": "medium", "seconds_spent": 30})
    label(me, c, "quality", {"quality": "bad", "seconds_spent": 20})  # c is not gold
    label(them, a, "quality", {"quality": "bad"})
    label(them, b, "quality", {"quality": "medium"})
    # 2 of the 13 questions differ from gold.
    label(me, a, "mcq", {"rubric_id": questions["id"], "answers": all_yes(questions)})
    label(me, a, "thumbs", {"events": [{"t_s": 4.6, "up": False}, {"t_s": 9.0, "up": True}]})

    stats = _stats(http, crew.supervisor.headers)
    mine, theirs = _row(stats, crew.labeler.id), _row(stats, crew.other_labeler.id)
    assert mine["gold_agreement"]["quality"] == 1.0 and mine["gold_items"]["quality"] == 2
    assert theirs["gold_agreement"]["quality"] == 0.5
    n = len(questions["questions"])
    assert mine["gold_agreement"]["mcq"] == pytest.approx((n - 2) / n)
    assert mine["gold_agreement"]["thumbs"] == pytest.approx(2 / 3)  # 1 of 1 vs 2 events
    assert theirs["gold_agreement"]["mcq"] is None and theirs["gold_items"]["mcq"] == 0
    assert mine["labels"] == {"mcq": 1, "quality": 3, "thumbs": 1, "markers": 0, "comparison": 0}
    assert mine["submissions"] == 5 and mine["median_seconds_per_label"] == 20.0
    assert mine["labels_per_hour"] is not None and mine["labels_per_hour"] > 0
    # Peers: a disagrees, b agrees, c has no other label.
    assert mine["peer_agreement"]["quality"] == 0.5

    # No longer gold: no longer counted.
    removed = http.delete(f"/api/episodes/{b}/gold/quality", headers=admin)
    assert removed.status_code == 200 and removed.json()["items"] == []
    assert http.delete(f"/api/episodes/{b}/gold/quality", headers=admin).status_code == 404
    after = _row(_stats(http, crew.admin.headers), crew.other_labeler.id)
    assert after["gold_agreement"]["quality"] == 0.0 and after["gold_items"]["quality"] == 1


def test_alpha_among_labelers_and_who_sees_which_rows(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    e1, e2, e3 = (make_episode(db).id for _ in range(3))
    other_task = make_episode(db, task="handover").id
    me, them = crew.labeler.headers, crew.other_labeler.headers
    # Hand-computed: good/good, bad/bad, good/bad → nominal α = 4/9 (see test_agreement).
    for episode, mine, theirs in ((e1, "good", "good"), (e2, "bad", "bad"), (e3, "good", "bad")):
        http.post(f"/api/episodes/{episode}/labels/quality", headers=me, json={"quality": mine})
        http.post(f"/api/episodes/{episode}/labels/quality", headers=them, json={"quality": theirs})
    http.post(f"/api/episodes/{other_task}/labels/quality", headers=me, json={"quality": "bad"})
    # Comparisons: the same pair both ways round with the same winner agree.
    http.post(
        "/api/comparisons",
        headers=me,
        json={"left_episode_id": e1, "right_episode_id": e2, "winner": "left"},
    )
    http.post(
        "/api/comparisons",
        headers=them,
        json={"left_episode_id": e2, "right_episode_id": e1, "winner": "right"},
    )

    stats = _stats(http, crew.supervisor.headers, task="pick_place")
    assert stats["task"] == "pick_place"
    assert stats["alpha"]["quality"] == pytest.approx(4 / 9)
    assert stats["alpha_units"]["quality"] == 3
    assert stats["alpha"]["comparison"] is None  # one value seen: undefined
    assert _row(stats, crew.labeler.id)["peer_agreement"]["comparison"] == 1.0
    assert _row(stats, crew.labeler.id)["labels"]["quality"] == 3  # handover left out
    assert {r["labeler_id"] for r in stats["labelers"]} >= {crew.labeler.id, crew.other_labeler.id}

    own = _stats(http, me)
    assert [r["labeler_id"] for r in own["labelers"]] == [crew.labeler.id]
    assert own["alpha"]["quality"] is not None
    assert http.get("/api/labelers/stats", headers=crew.tutor.headers).status_code == 403
    missing = http.get("/api/labelers/stats", params={"task": "juggling"}, headers=me)
    assert missing.status_code == 404


def test_a_bad_gold_label_gets_a_422_naming_the_field_and_changes_nothing(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    episode = make_episode(db, duration_s=5.0).id
    questions = rubric(http, crew.admin.headers)
    cases = [
        ({"kind": "quality", "expected": {"quality": "great"}}, "body.quality.expected.quality"),
        (
            {
                "kind": "mcq",
                "expected": {
                    "rubric_id": questions["id"],
                    "answers": {**all_yes(questions), "x": True},
                },
            },
            "body.expected.answers.x",
        ),
        (
            {"kind": "thumbs", "expected": {"events": [{"t_s": 6, "up": True}]}},
            "body.expected.events.0.t_s",
        ),
        (
            {"kind": "markers", "expected": {"markers": [{"index": 9, "t_s": 1}]}},
            "body.expected.markers.0.index",
        ),
        ({"kind": "comparison", "expected": {}}, "body"),
    ]
    before = row_counts(db)
    for body, field in cases:
        res = http.post(f"/api/episodes/{episode}/gold", headers=crew.admin.headers, json=body)
        assert field in fields(res), (body, res.text)
    assert row_counts(db) == before
