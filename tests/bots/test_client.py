"""A bot tutor whose ``finish`` was lost with the API: on its next session it finishes that
episode again instead of waiting on, or restarting, the robot that still records it."""

from __future__ import annotations

import asyncio
import subprocess
import time

import httpx
from sqlalchemy.orm import Session

from bots.client import BotClient, Credentials
from bots.runner import bot_seed
from bots.style import sample_style
from tests.backend.teleop.tutor import Tutor
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

FAST_OPERATOR_SEED = bot_seed(10, 0)  # a quick operator: the episode stays short


def test_a_finish_lost_with_the_api_is_sent_again_and_counts_once(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    user = make_user(db, "tutor")
    token = token_for(db, user)
    # The bot's earlier session: it started an episode, sent `finish` and lost the socket
    # before the API acted on it (the API stopped). The robot still records the episode.
    earlier = Tutor(api.url, token)
    earlier.send(type="join", tasks=["pick_place"])
    earlier.wait_for("assigned")
    earlier.send(type="start")
    lost = earlier.wait_for("state", state="teleop")["episode_id"]
    earlier.close()
    bot = BotClient(
        api.url,
        Credentials(user.username, token=token),
        "pick_place",
        sample_style(FAST_OPERATOR_SEED),
        seed=FAST_OPERATOR_SEED,
        episodes=1,
    )
    bot.report.driven.append(lost)
    bot.report.finished.append((lost, "success"))
    bot._finish_sent_at[lost] = time.monotonic()
    bot._done_ids.add(lost)

    report = asyncio.run(bot.run())

    assert report.finishes_resent == 1
    assert report.errors == []
    [(lost_again, _), (new, outcome)] = report.finished
    assert lost_again == lost and new != lost
    assert report.acknowledged == report.registered == {lost, new}
    observer = bearer(token_for(db, make_user(db, "supervisor")))
    with httpx.Client(base_url=api.url, timeout=10) as http:
        listed = {e["id"]: e for e in http.get("/api/episodes", headers=observer).json()["items"]}
    # Finished as the bot said, not ended as a failure by the next `start`.
    assert (listed[lost]["outcome"], listed[new]["outcome"]) == ("success", outcome)
