"""Ratings over HTTP: every comparison moves the two episodes' ratings at once, the ladder
is blind for labelers, and the labeling queue pairs episodes actively on those ratings."""

from __future__ import annotations

from typing import Any

import httpx
from sqlalchemy import update
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.rewards.models import EpisodeRating
from backend.rewards.ratings import PRIOR_SIGMA
from tests.backend.labeling.conftest import Crew
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer


def _compare(
    http: httpx.Client, headers: dict[str, str], left: str, right: str, winner: str
) -> None:
    body = {"left_episode_id": left, "right_episode_id": right, "winner": winner}
    res = http.post("/api/comparisons", headers=headers, json=body)
    assert res.status_code == 201, res.text


def _ladder(http: httpx.Client, headers: dict[str, str]) -> dict[str, dict[str, Any]]:
    res = http.get("/api/ratings", params={"task": "pick_place"}, headers=headers)
    assert res.status_code == 200, res.text
    return {item["episode_id"]: item for item in res.json()["items"]}


def test_each_comparison_moves_both_ratings_and_the_ladder_is_blind_for_labelers(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    a, b, c = (make_episode(db, tutor_id=crew.tutor.id).id for _ in range(3))
    me = crew.labeler.headers
    assert _ladder(http, me) == {}

    _compare(http, me, a, b, "left")
    first = _ladder(http, me)
    assert set(first) == {a, b}
    assert first[a]["mu"] > 0 > first[b]["mu"]
    assert first[a]["sigma"] < PRIOR_SIGMA and first[b]["sigma"] < PRIOR_SIGMA
    assert (first[a]["rank"], first[b]["rank"]) == (1, 2)
    assert first[a]["score_low"] < first[a]["score"] < first[a]["score_high"]
    assert {(i["comparisons"], i["method"], i["tutor_id"]) for i in first.values()} == {
        (1, "online", None)
    }

    # Another labeler agrees: a moves further up, and b further down.
    _compare(http, crew.other_labeler.headers, b, a, "right")
    second = _ladder(http, me)
    assert second[a]["mu"] > first[a]["mu"] and second[b]["mu"] < first[b]["mu"]
    assert second[a]["comparisons"] == 2
    # Judging the same pair again replaces the label: it still counts once.
    _compare(http, me, a, b, "tie")
    again = _ladder(http, me)
    assert again[a]["comparisons"] == 2 and again[a]["mu"] < second[a]["mu"]
    # A tie between a strong and a new episode pulls them together.
    _compare(http, me, a, c, "tie")
    tied = _ladder(http, me)
    assert tied[a]["mu"] < again[a]["mu"] and tied[c]["mu"] > 0

    # Supervisors see who recorded each episode; tutors do not read the ladder.
    assert {i["tutor_id"] for i in _ladder(http, crew.supervisor.headers).values()} == {
        crew.tutor.id
    }
    assert (
        http.get("/api/ratings", params={"task": "pick_place"}, headers=crew.tutor.headers)
    ).status_code == 403
    unknown = http.get("/api/ratings", params={"task": "juggling"}, headers=me)
    assert unknown.status_code == 404


def test_the_queue_offers_the_most_informative_pair_and_different_pairs_at_once(
    api: ApiServer, http: httpx.Client, db: Session, crew: Crew
) -> None:
    a, b, c, d = (make_episode(db).id for _ in range(4))
    # Every episode compared once (coverage), by someone else.
    _compare(http, crew.other_labeler.headers, a, c, "left")
    _compare(http, crew.other_labeler.headers, b, d, "left")
    # Then the ratings say: a and b are close and uncertain, c and d are settled far apart.
    for episode, mu, sigma in ((a, 0.0, 1.4), (b, 0.1, 1.4), (c, 6.0, 0.05), (d, -6.0, 0.05)):
        db.execute(
            update(EpisodeRating)
            .where(EpisodeRating.episode_id == episode)
            .values(mu=mu, sigma=sigma)
        )
    db.commit()

    def ask(headers: dict[str, str]) -> frozenset[str]:
        res = http.get(
            "/api/label/next", params={"task": "pick_place", "kind": "comparison"}, headers=headers
        )
        assert res.status_code == 200, res.text
        return frozenset((res.json()["left_episode_id"], res.json()["right_episode_id"]))

    assert ask(crew.labeler.headers) == {a, b}
    # Asked again by the same labeler: the same best pair (their own offer does not count).
    assert ask(crew.labeler.headers) == {a, b}
    # Another labeler asking meanwhile gets the next best pair, not the one just offered.
    fresh = bearer(token_for(db, make_user(db, "labeler")))
    assert ask(fresh) != {a, b}


def test_random_pairing_is_a_setting_away(db: Session, crew: Crew, settings: Settings) -> None:
    episodes = {make_episode(db).id for _ in range(3)}
    with (
        ApiServer(settings.model_copy(update={"pairing": "random"})) as api,
        httpx.Client(base_url=api.url, timeout=10) as http,
    ):
        seen = set()
        while True:
            res = http.get(
                "/api/label/next",
                params={"task": "pick_place", "kind": "comparison"},
                headers=crew.labeler.headers,
            )
            if res.status_code == 404:
                break
            pair = (res.json()["left_episode_id"], res.json()["right_episode_id"])
            assert frozenset(pair) not in seen
            seen.add(frozenset(pair))
            _compare(http, crew.labeler.headers, *pair, "left")
    assert {e for pair in seen for e in pair} == episodes and len(seen) == 3
