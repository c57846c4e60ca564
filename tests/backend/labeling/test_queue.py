"""The labeling queue: oldest first below target, never one's own episode or a repeat;
labelers asking at once are spread over episodes; comparisons stay within one task; an
episode without frames is never offered."""

from __future__ import annotations

import datetime as dt
import itertools
import uuid

import httpx
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.episodes.ingest import apply
from backend.episodes.service import soft_delete
from sim_fleet import contract
from tests.backend.labeling.conftest import Crew
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer


def _next(
    http: httpx.Client, headers: dict[str, str], kind: str, task: str = "pick_place"
) -> httpx.Response:
    return http.get("/api/label/next", params={"task": task, "kind": kind}, headers=headers)


def _entry(http: httpx.Client, headers: dict[str, str], task: str, kind: str) -> dict[str, int]:
    items = http.get("/api/label/queue", headers=headers).json()["items"]
    [entry] = [e for e in items if (e["task"], e["kind"]) == (task, kind)]
    return entry


def test_oldest_first_below_target_never_own_never_twice(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    own = make_episode(db, tutor_id=crew.labeler.id).id  # the oldest, recorded by the labeler
    e1 = make_episode(db, tutor_id=crew.tutor.id).id
    e2 = make_episode(db, status="failed", outcome="failure").id  # worth judging too
    e3 = make_episode(db, status="recovered", outcome=None).id
    make_episode(db, status="discarded", outcome="discard")
    make_episode(db, status="recording", outcome=None)
    gone = make_episode(db)
    soft_delete(db, gone)
    db.commit()
    make_episode(db, task="handover")
    me, them = crew.labeler.headers, crew.other_labeler.headers
    put = http.put(
        "/api/tasks/pick_place/label-targets", headers=crew.admin.headers, json={"quality": 1}
    )
    assert put.json() == {
        "task": "pick_place",
        "mcq": 2,
        "quality": 1,
        "thumbs": 1,
        "markers": 1,
        "comparison": 20,
    }
    assert _entry(http, me, "pick_place", "quality") == {
        "task": "pick_place",
        "kind": "quality",
        "target": 1,
        "episodes": 4,
        "backlog": 4,
        "available": 3,
        "done_by_me": 0,
        "done_by_me_since": None,
    }

    given = []
    while (res := _next(http, me, "quality")).status_code == 200:
        episode = res.json()["episode_id"]
        assert res.json() == {"kind": "quality", "task": "pick_place", "episode_id": episode}
        given.append(episode)
        posted = http.post(
            f"/api/episodes/{episode}/labels/quality", headers=me, json={"quality": "good"}
        )
        assert posted.status_code == 201
        assert len(given) <= 3
    assert given == [e1, e2, e3]
    assert res.status_code == 404 and res.json()["error"]["code"] == "nothing_to_label"
    assert _entry(http, me, "pick_place", "quality") | {"task": "", "kind": ""} == {
        "task": "",
        "kind": "",
        "target": 1,
        "episodes": 4,
        "backlog": 1,
        "available": 0,
        "done_by_me": 3,
        "done_by_me_since": None,
    }
    # The other labeler finds only the labeler's own episode left below target.
    assert _next(http, them, "quality").json()["episode_id"] == own
    # Below target for mcq (2): the first labeler's labels do not take it off the queue.
    http.post(f"/api/episodes/{e1}/labels/quality", headers=them, json={"quality": "bad"})
    assert _entry(http, them, "pick_place", "mcq")["available"] == 4
    assert _next(http, me, "mcq", "handover").status_code == 200
    assert _next(http, me, "mcq", "juggling").status_code == 404


def test_the_queue_counts_my_labels_since_a_time_and_my_labels_list_newest_first(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    first, second = make_episode(db).id, make_episode(db).id
    me = crew.labeler.headers
    for episode in (first, second):
        posted = http.post(
            f"/api/episodes/{episode}/labels/quality", headers=me, json={"quality": "good"}
        )
        assert posted.status_code == 201
    now = dt.datetime.now(dt.UTC)
    for since, expected in ((now - dt.timedelta(hours=1), 2), (now + dt.timedelta(hours=1), 0)):
        items = http.get(
            "/api/label/queue", headers=me, params={"since": since.isoformat()}
        ).json()["items"]
        [entry] = [e for e in items if (e["task"], e["kind"]) == ("pick_place", "quality")]
        assert (entry["done_by_me"], entry["done_by_me_since"]) == (2, expected)
    bad = http.get("/api/label/queue", headers=me, params={"since": "yesterday"})
    assert bad.status_code == 422

    def listed(order: str) -> list[str]:
        params = {"kind": "quality", "order": order}
        res = http.get("/api/labels", headers=me, params=params)
        return [label["episode_id"] for label in res.json()["items"]]

    assert listed("oldest") == [first, second]
    assert listed("newest") == [second, first]


def test_labelers_asking_at_once_get_different_episodes_while_that_stays_below_target(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    episodes = [make_episode(db).id for _ in range(3)]
    labelers = [bearer(token_for(db, make_user(db, "labeler"))) for _ in range(5)]
    # thumbs: target 1. Each labeler is given a different episode, oldest first; once all
    # are taken the oldest is given again rather than nothing.
    got = [_next(http, who, "thumbs").json()["episode_id"] for who in labelers]
    assert got == [*episodes, episodes[0], episodes[0]]
    # Asking again keeps one's own offer out of the count: the same answer.
    assert _next(http, labelers[1], "thumbs").json()["episode_id"] == episodes[1]
    # mcq: target 2, so two labelers share each episode.
    got = [_next(http, who, "mcq").json()["episode_id"] for who in labelers]
    assert got == [episodes[0], episodes[0], episodes[1], episodes[1], episodes[2]]
    # A label releases its offer: it counts as a label now, not twice.
    http.post(
        f"/api/episodes/{episodes[0]}/labels/thumbs", headers=labelers[0], json={"events": []}
    )
    fresh = bearer(token_for(db, make_user(db, "labeler")))
    assert _next(http, fresh, "thumbs").json()["episode_id"] == episodes[1]


def test_comparisons_pair_episodes_of_one_task_without_repeats(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    mine = make_episode(db, tutor_id=crew.labeler.id).id
    others = {make_episode(db).id for _ in range(3)}
    make_episode(db, task="handover")
    me = crew.labeler.headers
    assert _entry(http, me, "pick_place", "comparison")["available"] == 3
    judged = set()
    while (res := _next(http, me, "comparison")).status_code == 200:
        pair = res.json()
        assert pair["kind"] == "comparison" and pair["task"] == "pick_place"
        left, right = pair["left_episode_id"], pair["right_episode_id"]
        assert {left, right} <= others and left != right
        assert frozenset((left, right)) not in judged
        judged.add(frozenset((left, right)))
        posted = http.post(
            "/api/comparisons",
            headers=me,
            json={"left_episode_id": left, "right_episode_id": right, "winner": "left"},
        )
        assert posted.status_code == 201
        assert len(judged) <= 3
    assert judged == {frozenset(p) for p in itertools.combinations(others, 2)}
    assert res.json()["error"]["code"] == "nothing_to_label"
    assert mine not in {e for pair in judged for e in pair}
    entry = _entry(http, me, "pick_place", "comparison")
    assert (entry["available"], entry["done_by_me"], entry["backlog"]) == (0, 3, 4)


def test_each_episode_is_compared_until_its_target(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    episodes = {make_episode(db).id for _ in range(3)}
    http.put(
        "/api/tasks/pick_place/label-targets", headers=crew.admin.headers, json={"comparison": 1}
    )
    first = _next(http, crew.labeler.headers, "comparison").json()
    http.post(
        "/api/comparisons",
        headers=crew.labeler.headers,
        json={
            "left_episode_id": first["left_episode_id"],
            "right_episode_id": first["right_episode_id"],
            "winner": "right",
        },
    )
    rest = episodes - {first["left_episode_id"], first["right_episode_id"]}
    second = _next(http, crew.other_labeler.headers, "comparison").json()
    assert rest <= {second["left_episode_id"], second["right_episode_id"]}
    http.post(
        "/api/comparisons",
        headers=crew.other_labeler.headers,
        json={
            "left_episode_id": second["left_episode_id"],
            "right_episode_id": second["right_episode_id"],
            "winner": "tie",
        },
    )
    assert _next(http, crew.admin.headers, "comparison").status_code == 404
    assert _entry(http, crew.admin.headers, "pick_place", "comparison")["backlog"] == 0


def test_an_episode_recovered_without_frames_is_never_offered(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, crew: Crew
) -> None:
    # A shard that died before its episode's first frame: the partial file holds nothing.
    frameless = uuid.uuid4().hex
    recovered = contract.EpisodeRecovered(
        episode_id=frameless,
        file_path=f"episodes/{frameless}.mcap",
        bytes=0,
        sha256="",
        frame_count=0,
        duration_s=0.0,
        metadata={"robot": "s00-r001", "task": "pick_place"},
    )
    apply(db, settings.storage_dir, recovered)
    db.commit()
    with_frames = {make_episode(db, status="recovered", outcome=None).id, make_episode(db).id}
    me = crew.labeler.headers
    for kind in ("quality", "mcq", "thumbs", "markers", "comparison"):
        entry = _entry(http, me, "pick_place", kind)
        assert (entry["episodes"], entry["backlog"]) == (2, 2), (kind, entry)
    given = []
    while (res := _next(http, me, "quality")).status_code == 200:
        given.append(episode := res.json()["episode_id"])
        posted = http.post(
            f"/api/episodes/{episode}/labels/quality", headers=me, json={"quality": "good"}
        )
        assert posted.status_code == 201 and len(given) <= 2
    assert set(given) == with_frames
    assert res.json()["error"]["code"] == "nothing_to_label"
    pair = _next(http, me, "comparison").json()
    assert {pair["left_episode_id"], pair["right_episode_id"]} == with_frames
