"""Bot tutors against the real stack: Redis, the API over HTTP/WebSocket and a shard process."""

from __future__ import annotations

import asyncio
import subprocess

import httpx
from sqlalchemy.orm import Session

from backend.config import Settings
from bots import accounts
from bots.runner import run_bots, summarize
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

FAST_OPERATORS_SEED = 10  # both sampled styles run at about 1.9x: the test stays short


def test_two_bots_each_finish_an_episode_that_the_registry_lists(
    api: ApiServer, settings: Settings, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    names = accounts.ensure_bot_users(settings.database_url, settings.secret_key, 2)
    assert names == ["bot-000", "bot-001"]
    # One bot logs in with its password like a browser, the other uses an API token.
    credentials = [
        accounts.password_credentials(settings.secret_key, names[:1])[0],
        accounts.mint_tokens(settings.database_url, names[1:])[0],
    ]
    reports = asyncio.run(
        run_bots(api.url, credentials, "pick_place", episodes=1, seed=FAST_OPERATORS_SEED)
    )
    summary = summarize(reports, wall_s=1.0)
    assert summary["errors"] == 0, summary["error_samples"]
    assert summary["episodes_finished"] == summary["episodes_registered"] == 2
    assert summary["episodes_lost"] == 0
    assert summary["latency_samples"] > 100 and summary["latency_p50_ms"] < 200
    # The server announced each registration over the socket, within seconds of the finish.
    assert summary["registration_delay_max_s"] < 5.0

    # An observer with staff rights sees both episodes, each recorded under its own bot.
    observer = make_user(db, "supervisor")
    with httpx.Client(base_url=api.url, timeout=10) as http:
        listed = http.get("/api/episodes", headers=bearer(token_for(db, observer))).json()
    finished = {episode_id: outcome for r in reports for episode_id, outcome in r.finished}
    by_id = {item["id"]: item for item in listed["items"]}
    assert set(finished) <= set(by_id)
    for episode_id, outcome in finished.items():
        assert by_id[episode_id]["outcome"] == outcome
        assert by_id[episode_id]["task"] == "pick_place"
        assert by_id[episode_id]["frame_count"] > 100
    assert len({by_id[e]["tutor_id"] for e in finished}) == 2
    assert accounts.revoke_tokens(settings.database_url, names) == 1
