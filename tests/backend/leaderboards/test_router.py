"""GET /api/leaderboards/{tutors,labelers} over HTTP: who sees which rows, and the numbers
of a small data set worked out by hand (``tests/backend/leaderboards/data.py``)."""

from __future__ import annotations

import datetime as dt
from typing import Any

import httpx
import pytest
from sqlalchemy.orm import Session

from tests.backend.leaderboards.data import Board, build_board
from tests.services import ApiServer

FORBIDDEN = 403
ALL_TUTOR_ROWS = {("bob", "pick_place"), ("ada", "pick_place"), ("carl", "pick_place")}
ALL_TUTOR_ROWS |= {("bob", "handover")}
ALL_LABELER_ROWS = {"lou", "lena", "tess"}

# Who sees which rows, written by hand: (tutor rows, labeler rows), or 403.
SEEN: dict[str, tuple[set[tuple[str, str]] | int, set[str] | int]] = {
    "sue": (ALL_TUTOR_ROWS, ALL_LABELER_ROWS),  # supervisor: every row
    "root": (ALL_TUTOR_ROWS, ALL_LABELER_ROWS),  # admin: every row
    "ada": ({("ada", "pick_place")}, FORBIDDEN),  # tutor: their own rows
    "bob": ({("bob", "pick_place"), ("bob", "handover")}, FORBIDDEN),
    "lou": (FORBIDDEN, {"lou"}),  # labeler: their own row
    "tess": (set(), {"tess"}),  # tutor and labeler, no episodes yet: own rows of each
}


@pytest.fixture()
def board(api: ApiServer, http: httpx.Client, db: Session) -> Board:
    return build_board(db, http, dt.datetime.now(dt.UTC))


def _get(http: httpx.Client, board: Board, who: str, path: str, **params: Any) -> httpx.Response:
    return http.get(f"/api/leaderboards/{path}", params=params, headers=board.headers[who])


def _rows(body: dict[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    return {(r["username"], r["task"]): r for r in body["rows"]}


def test_each_caller_sees_exactly_the_rows_the_table_says(http: httpx.Client, board: Board) -> None:
    for who, (tutor_rows, labeler_rows) in SEEN.items():
        res = _get(http, board, who, "tutors")
        if tutor_rows == FORBIDDEN:
            assert res.status_code == 403, who
            assert res.json()["error"]["code"] == "forbidden"
        else:
            assert res.status_code == 200, (who, res.text)
            assert set(_rows(res.json())) == tutor_rows, who
            assert res.json()["own_rows_only"] is (who not in ("sue", "root"))
        res = _get(http, board, who, "labelers")
        if labeler_rows == FORBIDDEN:
            assert res.status_code == 403, who
        else:
            assert res.status_code == 200, (who, res.text)
            assert {r["username"] for r in res.json()["rows"]} == labeler_rows, who


def test_a_tutor_compares_with_the_task_medians_without_names(
    http: httpx.Client, board: Board
) -> None:
    res = _get(http, board, "ada", "tutors")
    text = res.text
    assert "bob" not in text and "carl" not in text
    medians = {m["task"]: m for m in res.json()["medians"]}
    # pick_place over ada, bob, carl: mean R 5, 8, 5; success 2/3, 1, 1/2; successful time
    # 25, 50, 10 s; episodes per hour 180, 2, 360; thumbs-downs per minute 4.5 (only ada's
    # episodes got thumbs).
    pick = medians["pick_place"]
    assert (pick["tutors"], pick["episodes"]) == (3, 17)
    assert pick["success_rate"] == pytest.approx(2 / 3)
    assert pick["median_success_s"] == pytest.approx(25.0)
    assert pick["episodes_per_hour"] == pytest.approx(180.0)
    assert pick["thumbs_down_per_min"] == pytest.approx(4.5)
    assert pick["mean_reward"] == pytest.approx(5.0)
    assert pick["fumbles_per_episode"] is None
    assert (medians["handover"]["tutors"], medians["handover"]["success_rate"]) == (1, 0.0)


def test_tutor_rows_by_hand(http: httpx.Client, board: Board) -> None:
    res = _get(http, board, "sue", "tutors", window_days=7)
    body = res.json()
    assert body["window_days"] == 7 and "simulator" in body["success_counted"]
    # By mean R, best first; ties by success rate; no R last.
    assert [(r["username"], r["task"]) for r in body["rows"]] == [
        ("bob", "pick_place"),
        ("ada", "pick_place"),
        ("carl", "pick_place"),
        ("bob", "handover"),
    ]
    rows = _rows(body)
    ada = rows[("ada", "pick_place")]
    # Three counted episodes (the deleted, discarded, recording and policy ones are not):
    # the simulator saw 2 successes, ada claimed 3; 20 and 30 s successes; 60 s at a robot
    # outside any session → 3 per 60 s = 180 per hour; her first episode got 2 and 1 downs
    # from two labelers (1.5) in 20 s: 4.5 per minute.
    assert (ada["episodes"], ada["episodes_recent"]) == (3, 3)
    assert ada["success_rate"] == pytest.approx(2 / 3)
    assert ada["tutor_success_rate"] == pytest.approx(1.0)
    assert ada["median_success_s"] == pytest.approx(25.0)
    assert ada["teleop_hours"] == pytest.approx(60 / 3600)
    assert ada["episodes_per_hour"] == pytest.approx(180.0)
    assert (ada["thumbs_down_per_min"], ada["thumbs_episodes"]) == (pytest.approx(4.5), 1)
    assert (ada["fumbles_per_episode"], ada["fumble_episodes"]) == (None, 0)  # no files
    assert (ada["mean_reward"], ada["rewarded_episodes"]) == (pytest.approx(5.0), 3)
    # The third was stale from the start; the labels posted on the first made it stale too.
    assert ada["stale_rewards"] == 2
    assert not ada["drift"]["success_rate"]["flagged"]  # three recent, none before
    # bob: two successes in a one-hour session: 2 per hour; his handover failure alone.
    bob = rows[("bob", "pick_place")]
    assert (bob["episodes"], bob["episodes_recent"], bob["success_rate"]) == (2, 0, 1.0)
    assert bob["teleop_hours"] == pytest.approx(1.0)
    assert bob["episodes_per_hour"] == pytest.approx(2.0)
    assert bob["median_success_s"] == pytest.approx(50.0)
    handover = rows[("bob", "handover")]
    assert (handover["success_rate"], handover["median_success_s"]) == (0.0, None)
    assert (handover["mean_reward"], handover["rewarded_episodes"]) == (None, 0)
    assert handover["episodes_per_hour"] == pytest.approx(120.0)
    # carl: six successes this week after six failures: success drifted up by 1, R by 6.
    carl = rows[("carl", "pick_place")]
    drift = carl["drift"]["success_rate"]
    assert (drift["recent"], drift["history"], drift["recent_n"], drift["history_n"]) == (
        1.0,
        0.0,
        6,
        6,
    )
    assert (drift["delta"], drift["flagged"], drift["direction"]) == (1.0, True, "up")
    reward = carl["drift"]["mean_reward"]
    assert (reward["recent"], reward["history"], reward["delta"]) == (8.0, 2.0, 6.0)
    assert reward["flagged"] and reward["direction"] == "up"
    assert carl["success_rate"] == 0.5 and carl["episodes_per_hour"] == pytest.approx(360.0)
    trend = carl["trend"]
    assert len(trend) == 8 and sum(b["episodes"] for b in trend) == 12
    assert (trend[-1]["episodes"], trend[-1]["success_rate"], trend[-1]["mean_reward"]) == (
        6,
        1.0,
        8.0,
    )
    # A 30-day window holds all of carl's episodes: nothing before it to drift from.
    wide = _rows(_get(http, board, "sue", "tutors", window_days=30).json())
    assert wide[("carl", "pick_place")]["drift"]["success_rate"]["history_n"] == 0
    # One task.
    one = _get(http, board, "sue", "tutors", task="handover").json()
    assert one["task"] == "handover" and set(_rows(one)) == {("bob", "handover")}


def test_labeler_rows_by_hand(http: httpx.Client, board: Board) -> None:
    body = _get(http, board, "sue", "labelers").json()
    assert [r["username"] for r in body["rows"]] == ["lou", "lena", "tess"]
    rows = {r["username"]: r for r in body["rows"]}
    # Gold (quality good): lou 1, lena 0. With each other: quality 0; thumbs F1 of
    # {↓2, ↓5, ↑8} and {↓2.3}: one match, 2·1 / (3 + 1) = 0.5; per label mean 0.25.
    lou, lena, tess = rows["lou"], rows["lena"], rows["tess"]
    assert (lou["labels"], lou["labels_recent"], lou["submissions"]) == (2, 2, 2)
    assert (lou["gold_agreement"], lou["gold_items"]) == (1.0, 1)
    assert (lena["gold_agreement"], lena["gold_items"]) == (0.0, 1)
    assert (lou["peer_agreement"], lou["peer_items"]) == (pytest.approx(0.25), 2)
    assert lena["peer_agreement"] == pytest.approx(0.25)
    assert (tess["labels"], tess["gold_agreement"], tess["labels_per_hour"]) == (0, None, None)
    assert not lou["drift"]["gold_agreement"]["flagged"]  # one label
    medians = body["medians"]
    assert (medians["labelers"], medians["gold_agreement"]) == (3, 0.5)
    assert medians["peer_agreement"] == pytest.approx(0.25)
    # α is the QC page's.
    stats = http.get("/api/labelers/stats", headers=board.headers["sue"]).json()
    assert body["alpha"] == stats["alpha"]
    # A labeler: their own row, everyone's medians.
    mine = _get(http, board, "lena", "labelers").json()
    assert [r["username"] for r in mine["rows"]] == ["lena"]
    assert mine["medians"] == medians and mine["own_rows_only"] is True


def test_bad_queries_are_refused_and_change_nothing(http: httpx.Client, board: Board) -> None:
    for path in ("tutors", "labelers"):
        res = _get(http, board, "sue", path, task="juggling")
        assert res.status_code == 404, res.text
        assert "pick_place" in res.json()["error"]["detail"]["expected"]  # the valid tasks
        for window in (0, 366, "week"):
            res = _get(http, board, "sue", path, window_days=window)
            assert res.status_code == 422, res.text
            assert res.json()["error"]["detail"][0]["field"] == "query.window_days"
