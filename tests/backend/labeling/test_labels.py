"""Labels over HTTP: each kind round-trips, bad payloads change nothing, a second label
replaces the first and history keeps both, labels stay hidden until one labels oneself."""

from __future__ import annotations

import httpx
from sqlalchemy.orm import Session

from tests.backend.labeling.conftest import Crew
from tests.backend.labeling.support import all_yes, fields, row_counts, rubric
from tests.factories import make_episode
from tests.services import ApiServer


def test_every_label_kind_round_trips(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    episode = make_episode(db, tutor_id=crew.tutor.id, duration_s=12.0).id
    other = make_episode(db, tutor_id=crew.tutor.id).id
    me = crew.labeler.headers
    questions = rubric(http, me)
    answers = all_yes(questions) | {questions["questions"][0]["key"]: False}

    mcq = http.post(
        f"/api/episodes/{episode}/labels/mcq",
        headers=me,
        json={"rubric_id": questions["id"], "answers": answers, "seconds_spent": 41.5},
    )
    assert mcq.status_code == 201, mcq.text
    weights = {q["key"]: q["weight"] for q in questions["questions"]}
    expected = 10 * sum(w for k, w in weights.items() if answers[k]) / sum(weights.values())
    assert mcq.json()["payload"] == {
        "rubric_id": questions["id"],
        "rubric_version": 1,
        "answers": answers,
        "score": expected,
    }
    quality = http.post(
        f"/api/episodes/{episode}/labels/quality", headers=me, json={"quality": "medium"}
    )
    thumbs = http.post(
        f"/api/episodes/{episode}/labels/thumbs",
        headers=me,
        json={
            "events": [
                {"t_s": 7.25, "up": False, "note": "dropped the cube"},
                {"t_s": 1.5, "up": True},
                {"t_s": 12.0, "up": True},  # the last frame
            ]
        },
    )
    markers = http.post(
        f"/api/episodes/{episode}/labels/markers",
        headers=me,
        json={"markers": [{"index": 2, "t_s": 9.5}, {"index": 0, "t_s": 2.0}]},
    )
    comparison = http.post(
        "/api/comparisons",
        headers=me,
        json={"left_episode_id": episode, "right_episode_id": other, "winner": "tie"},
    )
    for res in (quality, thumbs, markers, comparison):
        assert res.status_code == 201, res.text

    got = http.get(f"/api/episodes/{episode}/labels", headers=me).json()
    assert [m["payload"] for m in got["mcq"]] == [mcq.json()["payload"]]
    assert got["mcq"][0]["seconds_spent"] == 41.5
    assert [q["payload"] for q in got["quality"]] == [{"quality": "medium"}]
    assert got["thumbs"][0]["payload"]["events"] == [
        {"t_s": 1.5, "up": True, "note": ""},
        {"t_s": 7.25, "up": False, "note": "dropped the cube"},
        {"t_s": 12.0, "up": True, "note": ""},
    ]
    assert got["markers"][0]["payload"]["markers"] == [
        {"index": 0, "name": "grasp_object", "t_s": 2.0},
        {"index": 2, "name": "place_in_tote", "t_s": 9.5},
    ]
    [compared] = got["comparisons"]
    assert (compared["task"], compared["left_episode_id"], compared["right_episode_id"]) == (
        "pick_place",
        episode,
        other,
    )
    assert compared["payload"] == {"winner": "tie"}
    for kind in ("mcq", "quality", "thumbs", "markers"):
        [label] = got[kind]
        assert label["labeler_id"] == crew.labeler.id and label["superseded_at"] is None
    assert got["hidden"] == dict.fromkeys(("mcq", "quality", "thumbs", "markers", "comparison"), 0)
    mine = http.get("/api/labels", params={"kind": "thumbs"}, headers=me).json()
    assert mine["total"] == 1 and mine["items"][0]["id"] == thumbs.json()["id"]


def test_bad_payloads_get_a_422_naming_the_field_and_change_nothing(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    episode = make_episode(db, duration_s=10.0).id
    other = make_episode(db).id
    elsewhere = make_episode(db, task="handover").id
    recording = make_episode(db, status="recording", outcome=None).id
    me = crew.labeler.headers
    pick, hand = rubric(http, me), rubric(http, me, "handover")
    answers = all_yes(pick)
    missing_one = dict(list(answers.items())[1:])
    labels = f"/api/episodes/{episode}/labels"
    cases = [
        (
            f"{labels}/mcq",
            {"rubric_id": pick["id"], "answers": {**answers, "bogus": True}},
            "body.answers.bogus",
        ),
        (f"{labels}/mcq", {"rubric_id": pick["id"], "answers": missing_one}, "body.answers"),
        (f"{labels}/mcq", {"rubric_id": pick["id"]}, "body.answers"),
        (f"{labels}/mcq", {"rubric_id": hand["id"], "answers": all_yes(hand)}, "body.rubric_id"),
        (
            f"{labels}/mcq",
            {"rubric_id": pick["id"], "answers": {**answers, "in_tote": "yes"}},
            "body.answers.in_tote",
        ),
        (f"{labels}/thumbs", {"events": [{"t_s": 10.5, "up": True}]}, "body.events.0.t_s"),
        (f"{labels}/thumbs", {"events": [{"t_s": -1, "up": True}]}, "body.events.0.t_s"),
        (
            f"{labels}/thumbs",
            {"events": [{"t_s": 1, "up": True, "note": "x" * 201}]},
            "body.events.0.note",
        ),
        (f"{labels}/thumbs", {"events": [{"t_s": 1, "up": True}] * 201}, "body.events"),
        (f"{labels}/markers", {"markers": [{"index": 3, "t_s": 1}]}, "body.markers.0.index"),
        (
            f"{labels}/markers",
            {"markers": [{"index": 0, "t_s": 1}, {"index": 0, "t_s": 2}]},
            "body.markers",
        ),
        (
            f"{labels}/markers",
            {"markers": [{"index": 1, "name": "grasp_object", "t_s": 1}]},
            "body.markers.0.name",
        ),
        (f"{labels}/markers", {"markers": [{"index": 1, "t_s": 11}]}, "body.markers.0.t_s"),
        (f"{labels}/quality", {"quality": "great"}, "body.quality"),
        (f"{labels}/quality", {"quality": "good", "seconds_spent": -0.5}, "body.seconds_spent"),
        (f"{labels}/quality", {"quality": "good", "seconds_spent": 3601}, "body.seconds_spent"),
        (f"{labels}/quality", {"quality": "good", "stars": 5}, "body.stars"),
        (f"/api/episodes/{recording}/labels/quality", {"quality": "good"}, "path.episode_id"),
        (
            "/api/comparisons",
            {"left_episode_id": episode, "right_episode_id": other, "winner": "both"},
            "body.winner",
        ),
        (
            "/api/comparisons",
            {"left_episode_id": episode, "right_episode_id": elsewhere, "winner": "left"},
            "body.right_episode_id",
        ),
        (
            "/api/comparisons",
            {"left_episode_id": episode, "right_episode_id": episode, "winner": "left"},
            "body.right_episode_id",
        ),
        (
            "/api/comparisons",
            {"left_episode_id": "nope", "right_episode_id": other, "winner": "left"},
            "body.left_episode_id",
        ),
        (
            "/api/comparisons",
            {
                "left_episode_id": episode,
                "right_episode_id": other,
                "winner": "left",
                "seconds_spent": -1,
            },
            "body.seconds_spent",
        ),
    ]
    before = row_counts(db)
    wrong = []
    for path, body, field in cases:
        res = http.post(path, headers=me, json=body)
        if res.status_code != 422 or field not in fields(res):
            wrong.append(f"{path} {body}: {res.status_code} {res.text[:300]}")
    assert wrong == []
    assert row_counts(db) == before
    missing = http.post("/api/episodes/nope/labels/quality", headers=me, json={"quality": "good"})
    assert missing.status_code == 404


def test_a_second_label_supersedes_the_first_and_history_keeps_both(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    a, b = make_episode(db).id, make_episode(db).id
    me, them = crew.labeler.headers, crew.other_labeler.headers
    path = f"/api/episodes/{a}/labels/quality"
    first = http.post(path, headers=me, json={"quality": "good"}).json()
    theirs = http.post(path, headers=them, json={"quality": "good"}).json()
    second = http.post(path, headers=me, json={"quality": "bad"}).json()
    # The same pair the other way round is the same item.
    http.post(
        "/api/comparisons",
        headers=me,
        json={"left_episode_id": a, "right_episode_id": b, "winner": "left"},
    )
    again = http.post(
        "/api/comparisons",
        headers=me,
        json={"left_episode_id": b, "right_episode_id": a, "winner": "left"},
    )
    assert again.status_code == 201

    current = http.get(f"/api/episodes/{a}/labels", headers=crew.supervisor.headers).json()
    assert sorted((q["id"], q["payload"]["quality"]) for q in current["quality"]) == [
        (theirs["id"], "good"),
        (second["id"], "bad"),
    ]
    assert [c["left_episode_id"] for c in current["comparisons"]] == [b]
    history = http.get(
        f"/api/episodes/{a}/labels", params={"history": "true"}, headers=crew.admin.headers
    ).json()
    by_id = {q["id"]: q for q in history["quality"]}
    assert set(by_id) == {first["id"], theirs["id"], second["id"]}
    assert by_id[first["id"]]["superseded_at"] is not None
    assert by_id[second["id"]]["superseded_at"] is None
    assert by_id[theirs["id"]]["superseded_at"] is None
    assert len(history["comparisons"]) == 2
    refused = http.get(f"/api/episodes/{a}/labels", params={"history": "true"}, headers=me)
    assert refused.status_code == 403
    assert row_counts(db)["label_quality"] == 3


def test_a_labeler_sees_others_labels_only_after_labeling_that_kind(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    a, b = make_episode(db).id, make_episode(db).id
    me, them = crew.labeler.headers, crew.other_labeler.headers
    questions = rubric(http, them)
    http.post(f"/api/episodes/{a}/labels/quality", headers=them, json={"quality": "bad"})
    http.post(
        f"/api/episodes/{a}/labels/mcq",
        headers=them,
        json={"rubric_id": questions["id"], "answers": all_yes(questions)},
    )
    http.post(
        "/api/comparisons",
        headers=them,
        json={"left_episode_id": a, "right_episode_id": b, "winner": "right"},
    )

    blind = http.get(f"/api/episodes/{a}/labels", headers=me).json()
    assert blind["quality"] == blind["mcq"] == blind["comparisons"] == []
    assert blind["hidden"] == {"mcq": 1, "quality": 1, "thumbs": 0, "markers": 0, "comparison": 1}
    listed = http.get("/api/labels", params={"kind": "quality", "episode_id": a}, headers=me)
    assert listed.json()["total"] == 0
    snooping = http.get(
        "/api/labels", params={"kind": "quality", "labeler_id": crew.other_labeler.id}, headers=me
    )
    assert snooping.status_code == 403

    http.post(f"/api/episodes/{a}/labels/quality", headers=me, json={"quality": "good"})
    http.post(
        "/api/comparisons",
        headers=me,
        json={"left_episode_id": b, "right_episode_id": a, "winner": "left"},
    )
    seen = http.get(f"/api/episodes/{a}/labels", headers=me).json()
    assert sorted(q["payload"]["quality"] for q in seen["quality"]) == ["bad", "good"]
    assert len(seen["comparisons"]) == 2
    assert seen["mcq"] == [] and seen["hidden"]["mcq"] == 1  # still not answered by me

    everything = http.get(f"/api/episodes/{a}/labels", headers=crew.supervisor.headers).json()
    assert len(everything["mcq"]) == 1 and len(everything["quality"]) == 2
    assert http.get(f"/api/episodes/{a}/labels", headers=crew.tutor.headers).status_code == 403


def test_tutors_cannot_label_and_nobody_judges_their_own_demonstration(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    by_tutor = make_episode(db, tutor_id=crew.tutor.id).id
    by_admin = make_episode(db, tutor_id=crew.admin.id).id
    before = row_counts(db)
    refused = http.post(
        f"/api/episodes/{by_tutor}/labels/quality",
        headers=crew.tutor.headers,
        json={"quality": "good"},
    )
    assert refused.status_code == 403 and refused.json()["error"]["code"] == "forbidden"
    for path in ("/api/label/queue", "/api/label/next?task=pick_place&kind=mcq"):
        assert http.get(path, headers=crew.tutor.headers).status_code == 403
    own = http.post(
        f"/api/episodes/{by_admin}/labels/quality",
        headers=crew.admin.headers,
        json={"quality": "good"},
    )
    assert own.status_code == 403
    assert "you recorded episode" in own.json()["error"]["message"]
    own_pair = http.post(
        "/api/comparisons",
        headers=crew.admin.headers,
        json={"left_episode_id": by_tutor, "right_episode_id": by_admin, "winner": "left"},
    )
    assert own_pair.status_code == 403
    assert row_counts(db) == before
    # Admins label what others recorded.
    ok = http.post(
        f"/api/episodes/{by_tutor}/labels/quality",
        headers=crew.admin.headers,
        json={"quality": "good"},
    )
    assert ok.status_code == 201
