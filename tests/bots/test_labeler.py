"""Bot labelers against the real stack: Redis, the API over HTTP, episodes registered from
``fleet:events`` by the API's event consumer."""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
import redis
from sqlalchemy.orm import Session

from backend.config import Settings
from bots.client import Credentials
from bots.demonstrations import announce, record_demonstrations, wait_until_registered
from bots.labeler import KINDS
from bots.labeler_runner import comparison_agreement, run_labelers, summarize_labelers
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

EPISODES = 10
# Enough comparisons per episode that every labeler judges every pair it may see.
COMPARISONS_PER_EPISODE = 20


def _all_labels(http: httpx.Client, headers: dict[str, str], kind: str) -> list[dict[str, Any]]:
    items: list[dict[str, Any]] = []
    while True:
        params = {"kind": kind, "history": "true", "limit": 500, "offset": len(items)}
        page = http.get("/api/labels", params=params, headers=headers).json()
        items += page["items"]
        if len(items) >= page["total"]:
            return items


def test_bot_labelers_labels_all_arrive_never_on_their_own_episode_and_follow_the_truth(
    api: ApiServer, settings: Settings, db: Session, redis_client: redis.Redis
) -> None:
    tutor = make_user(db, "tutor")
    # Someone who teleoperates and labels: the queue must never give them their own episode.
    tutor_labeler = make_user(db, "tutor", "labeler")
    labelers = [make_user(db, "labeler"), make_user(db, "labeler"), tutor_labeler]
    admin = bearer(token_for(db, make_user(db, "admin")))
    demos = record_demonstrations(
        settings.storage_dir, EPISODES, ["pick_place"], [tutor.id, tutor_labeler.id], seed=5
    )
    own = {d.episode_id for d in demos if d.tutor_id == tutor_labeler.id}
    announce(redis_client, demos)
    wait_until_registered(api.url, admin, [d.episode_id for d in demos])
    with httpx.Client(base_url=api.url, timeout=30) as http:
        targets = {"comparison": COMPARISONS_PER_EPISODE}
        res = http.put("/api/tasks/pick_place/label-targets", json=targets, headers=admin)
        assert res.status_code == 200, res.text

        credentials = [Credentials(u.username, token=token_for(db, u)) for u in labelers]
        # No waiting between labels, and no time limit: each bot stops once the queue has
        # nothing left for it.
        reports = asyncio.run(run_labelers(api.url, credentials, speedup=0.0, seed=3))
        summary = summarize_labelers(reports, wall_s=1.0)
        assert summary["errors"] == 0, summary["error_samples"]

        # Every label a bot was told is stored is stored: the bots' own count, and all
        # labels read back by an admin.
        stored = {kind: _all_labels(http, admin, kind) for kind in KINDS}
        assert summary["labels"] > 60
        assert summary["labels_lost"] == 0 and summary["labels_unacknowledged"] == 0
        assert summary["labels_stored"] == summary["labels"]
        assert sum(len(items) for items in stored.values()) == summary["labels"]
        for kind in KINDS:
            assert len(stored[kind]) == summary["labels_by_kind"][kind], kind

        # Every episode got its target of each episode kind (default targets); no pair is
        # left that a labeler could still judge.
        queue = http.get("/api/label/queue", headers=bearer(credentials[0].token or "")).json()
        for entry in queue["items"]:
            if entry["task"] == "pick_place":
                left = entry["available"] if entry["kind"] == "comparison" else entry["backlog"]
                assert left == 0, entry

    # None of the tutor-labeler's labels is on an episode they recorded.
    assert summary["own_episodes_offered"] == 0
    theirs = [label for items in stored.values() for label in items]
    theirs = [label for label in theirs if label["labeler_id"] == tutor_labeler.id]
    assert theirs, "the tutor-labeler labeled the others' episodes"
    for label in theirs:
        touched = {
            label.get("episode_id"),
            label.get("left_episode_id"),
            label.get("right_episode_id"),
        }
        assert not touched & own, label

    # Noisy as they are, the bots pick the truly better episode more often than not.
    assert summary["labels_by_kind"]["comparison"] >= 40
    agreement = comparison_agreement(reports)
    assert agreement is not None and agreement > 0.6, agreement
