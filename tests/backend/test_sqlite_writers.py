"""SQLite writers under load: fifty writes at once, beside a writer of the same process that
keeps the database busy, all answer 201 and are all stored (writers take turns in arrival
order, and those waiting never hold every thread the one writing needs to finish); a write
that other processes keep out past the busy timeout gets a 503 with ``Retry-After`` and
changes nothing."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import pytest
import redis
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from backend.auth.models import ApiToken
from backend.config import Settings
from backend.db import make_engine
from backend.fleet.models import Task
from backend.sqlite_writers import TurnLock, starts_write
from tests.backend.labeling.support import all_yes, row_counts
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer

LABELERS = 5
EPISODES = 10  # LABELERS × EPISODES label writes at once
# The busy writer holds each transaction this long [s], and keeps at it past the busy
# timeout (10 s), unless the requests are all answered first.
HOLD_S = 0.2
BUSY_FOR_S = 15.0


def _keep_writing(
    database_url: str, started: threading.Event, stop: threading.Event, commits: list[float]
) -> None:
    """A slow writer of the API's process (as the fleet-event consumer applying a burst
    is): short gaps between transactions that each hold the write lock for HOLD_S."""
    engine = make_engine(database_url)
    try:
        with engine.connect() as conn:
            deadline = time.monotonic() + BUSY_FOR_S
            while not stop.is_set() and time.monotonic() < deadline:
                conn.execute(update(Task).where(Task.name == "pick_place").values(title=Task.title))
                started.set()
                time.sleep(HOLD_S)
                conn.commit()
                commits.append(time.monotonic())
    finally:
        started.set()
        engine.dispose()


def _label_request(
    k: int, episodes: list[str], headers: list[dict[str, str]], rubric: dict[str, Any]
) -> tuple[str, dict[str, Any], dict[str, str]]:
    """Write ``k``: labeler ``k % LABELERS`` on episode ``k // LABELERS``, kinds in turn."""
    who, j = k % LABELERS, k // LABELERS
    episode = episodes[j]
    kind = ("quality", "thumbs", "markers", "mcq", "comparison")[(who + j) % 5]
    bodies: dict[str, tuple[str, dict[str, Any]]] = {
        "quality": (f"/api/episodes/{episode}/labels/quality", {"quality": "good"}),
        "thumbs": (
            f"/api/episodes/{episode}/labels/thumbs",
            {"events": [{"t_s": 1.0 + who, "up": who % 2 == 0}]},
        ),
        "markers": (
            f"/api/episodes/{episode}/labels/markers",
            {"markers": [{"index": 0, "t_s": 2.0}]},
        ),
        "mcq": (
            f"/api/episodes/{episode}/labels/mcq",
            {"rubric_id": rubric["id"], "answers": all_yes(rubric)},
        ),
        "comparison": (
            "/api/comparisons",
            {
                "left_episode_id": episode,
                "right_episode_id": episodes[(j + 1) % EPISODES],
                "winner": "left",
            },
        ),
    }
    path, body = bodies[kind]
    return path, body, headers[who]


def _send_beside_a_busy_writer(
    url: str, database_url: str, requests: list[tuple[str, dict[str, Any], dict[str, str]]]
) -> list[httpx.Response]:
    """POST every request at once while ``_keep_writing`` runs; the answers, in order."""
    started, stop, commits = threading.Event(), threading.Event(), []
    writer = threading.Thread(target=_keep_writing, args=(database_url, started, stop, commits))
    writer.start()
    try:
        assert started.wait(10)
        with (
            httpx.Client(base_url=url, timeout=60) as http,
            ThreadPoolExecutor(max_workers=len(requests)) as pool,
        ):
            answers = list(pool.map(lambda r: http.post(r[0], json=r[1], headers=r[2]), requests))
        answered_at = time.monotonic()
    finally:
        stop.set()
        writer.join()
    # The slow writer got its turns too, while the requests were being answered.
    assert any(t < answered_at for t in commits)
    return answers


def test_concurrent_label_writes_beside_a_busy_writer_all_succeed_and_are_stored(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    users = [make_user(db, "labeler") for _ in range(LABELERS)]
    headers = [bearer(token_for(db, user)) for user in users]
    episodes = [make_episode(db, duration_s=12.0).id for _ in range(EPISODES)]
    rubric = http.get("/api/tasks/pick_place/rubric", headers=headers[0]).json()
    requests = [_label_request(k, episodes, headers, rubric) for k in range(LABELERS * EPISODES)]

    answers = _send_beside_a_busy_writer(api.url, settings.database_url, requests)

    assert [(r.status_code, r.text[:200]) for r in answers if r.status_code != 201] == []
    counts = row_counts(db)
    kinds = ("label_mcq", "label_quality", "label_thumbs", "label_marker", "label_comparison")
    assert sum(counts[table] for table in kinds) == len(requests)
    # The tokens' last use, written at commit, was stored as well.
    ids = [user.id for user in users]
    used = db.scalars(select(ApiToken.last_used_at).where(ApiToken.user_id.in_(ids))).all()
    assert len(used) == LABELERS and all(at is not None for at in used)


def test_concurrent_writes_committed_after_their_response_is_built_all_succeed(
    api: ApiServer, db: Session, settings: Settings
) -> None:
    """Routes that commit in ``get_db`` after validating their response (API tokens here):
    the writer holding the lock needs a thread then, and waiting writers must not hold all."""
    users = [make_user(db, "labeler") for _ in range(LABELERS)]
    headers = [bearer(token_for(db, user)) for user in users]
    requests = [
        ("/api/auth/tokens", {"name": f"script {k}"}, headers[k % LABELERS])
        for k in range(LABELERS * EPISODES)
    ]

    answers = _send_beside_a_busy_writer(api.url, settings.database_url, requests)

    assert [(r.status_code, r.text[:200]) for r in answers if r.status_code != 201] == []
    db.rollback()
    ids = [user.id for user in users]
    stored = db.scalars(select(ApiToken.name).where(ApiToken.user_id.in_(ids))).all()
    assert sorted(stored) == sorted(["test"] * LABELERS + [body["name"] for _, body, _ in requests])


@pytest.fixture()
def impatient_api(settings: Settings, redis_client: redis.Redis) -> Iterator[ApiServer]:
    with ApiServer(settings.model_copy(update={"database_busy_timeout_s": 0.5})) as server:
        yield server


def test_a_write_kept_out_past_the_busy_timeout_gets_503_and_changes_nothing(
    impatient_api: ApiServer, db: Session, settings: Settings
) -> None:
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    episode = make_episode(db).id
    path = f"/api/episodes/{episode}/labels/quality"
    # A plain connection stands for another process's writer (a worker, the command line).
    other = sqlite3.connect(settings.database_url.split("///", 1)[1], isolation_level=None)
    with httpx.Client(base_url=impatient_api.url, timeout=30) as http:
        other.execute("BEGIN IMMEDIATE")
        try:
            refused = http.post(path, json={"quality": "bad"}, headers=labeler)
        finally:
            other.execute("ROLLBACK")
            other.close()
        assert refused.status_code == 503, refused.text
        assert refused.headers["Retry-After"] == "1"
        assert refused.json()["error"]["code"] == "database_busy"
        assert row_counts(db)["label_quality"] == 0

        again = http.post(path, json={"quality": "bad"}, headers=labeler)
        assert again.status_code == 201, again.text
        assert row_counts(db)["label_quality"] == 1


def test_turns_are_given_in_arrival_order_and_a_waiter_that_gives_up_leaves_the_queue() -> None:
    lock, order = TurnLock(), []
    assert lock.acquire(1.0)

    def wait_turn(k: int) -> None:
        assert lock.acquire(10.0)
        order.append(k)
        lock.release()

    waiters = []
    for k in range(8):
        waiters.append(threading.Thread(target=wait_turn, args=(k,)))
        waiters[-1].start()
        time.sleep(0.02)  # arrive one after another
    assert not lock.acquire(0.05)  # gives up; must not be handed a turn later
    lock.release()
    for waiter in waiters:
        waiter.join()
    assert order == list(range(8))
    assert lock.acquire(0.0)  # free again: the one that gave up holds nothing


@pytest.mark.parametrize(
    ("sql", "writes"),
    [
        ("INSERT INTO label_quality (quality) VALUES (?)", True),
        ("\n  update episode SET status=?", True),
        ("-- note\nDELETE FROM gold_label", True),
        ("/* bulk */ REPLACE INTO t VALUES (1)", True),
        ("WITH x AS (SELECT 1) INSERT INTO t SELECT * FROM x", True),
        ("BEGIN IMMEDIATE", True),
        ("SAVEPOINT sa_savepoint_1", True),
        ("CREATE INDEX ix ON t (a)", True),
        ("SELECT * FROM episode WHERE note = 'update'", False),
        ("WITH x AS (SELECT 1) SELECT * FROM x", False),
        ("BEGIN", False),
        ("PRAGMA journal_mode=WAL", False),
    ],
)
def test_writes_are_told_from_reads(sql: str, writes: bool) -> None:
    assert starts_write(sql) is writes
