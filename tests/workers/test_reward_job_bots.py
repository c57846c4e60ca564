"""A bot-labeled stack: bot tutors' demonstrations registered by the API, bot labelers
labeling them over HTTP, the reward job run on the task; every labeled episode gets R, and
R orders the episodes as their hidden ground-truth quality does."""

from __future__ import annotations

import asyncio

import httpx
import redis
from scipy.stats import kendalltau
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.labeling.ground_truth import assess_episode
from backend.replay.wire import decode_payload
from bots.client import Credentials
from bots.demonstrations import announce, record_demonstrations, wait_until_registered
from bots.labeler_runner import run_labelers, summarize_labelers
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from workers.rewards.job import run_reward_job
from workers.runtime import run_job

EPISODES = 16
# Four labels of each episode kind and eight comparisons per episode average the bots'
# noise down far enough for a ranking of sixteen episodes.
TARGETS = {"mcq": 4, "quality": 4, "comparison": 8}


def _truth(http: httpx.Client, headers: dict[str, str], episode_id: str) -> float:
    """The episode's ground-truth quality, computed as the bot labelers compute it."""
    detail = http.get(f"/api/episodes/{episode_id}", headers=headers).json()
    task = http.get(f"/api/tasks/{detail['task']}", headers=headers).json()
    header, arrays = decode_payload(
        http.get(f"/api/episodes/{episode_id}/replay", headers=headers).content
    )
    truth = assess_episode(
        detail.get("summary") or {},
        float(header.get("duration_s") or 0.0),
        task=detail["task"],
        subtasks=task["subtasks"],
        nominal_s=float(task["nominal_duration_s"]),
        t_s=arrays["t_s"],
        gripper=arrays["gripper"],
        object_pos=arrays["object_pos"],
        target_pos=arrays.get("target_pos"),
        outcome=detail.get("outcome"),
    )
    return truth.quality


def test_bot_labels_give_every_labeled_episode_a_reward_ordered_like_the_truth(
    api: ApiServer, settings: Settings, db: Session, redis_client: redis.Redis
) -> None:
    tutors = [make_user(db, "tutor"), make_user(db, "tutor")]
    labelers = [make_user(db, "labeler") for _ in range(4)]
    admin = bearer(token_for(db, make_user(db, "admin")))
    demos = record_demonstrations(
        settings.storage_dir, EPISODES, ["pick_place"], [t.id for t in tutors], seed=11
    )
    announce(redis_client, demos)
    wait_until_registered(api.url, admin, [d.episode_id for d in demos])
    with httpx.Client(base_url=api.url, timeout=30) as http:
        res = http.put("/api/tasks/pick_place/label-targets", json=TARGETS, headers=admin)
        assert res.status_code == 200, res.text
        credentials = [Credentials(u.username, token=token_for(db, u)) for u in labelers]
        reports = asyncio.run(run_labelers(api.url, credentials, speedup=0.0, seed=4))
        summary = summarize_labelers(reports, wall_s=1.0)
        assert summary["errors"] == 0, summary["error_samples"]

        res = http.post(
            "/api/jobs", json={"kind": "rewards", "params": {"task": "pick_place"}}, headers=admin
        )
        assert res.status_code == 201, res.text
        assert run_job(res.json()["id"], run_reward_job, settings) == "succeeded"

        rewards = http.get(
            "/api/rewards", params={"task": "pick_place", "limit": 100}, headers=admin
        ).json()
        got = {item["episode_id"]: item for item in rewards["items"]}
        assert set(got) == {d.episode_id for d in demos}, "every episode was labeled"
        assert all(item["reward"] is not None and not item["stale"] for item in got.values())
        for item in got.values():
            assert set(item["breakdown"]["scores"]) == {"mcq", "comparison", "quality"}
        truth = {e: _truth(http, admin, e) for e in got}
        detail = http.get(f"/api/episodes/{demos[0].episode_id}/reward", headers=admin).json()
        assert detail["track"] is not None and len(detail["track"]["t_s"]) > 100

    episodes = sorted(got)
    reward = [got[e]["reward"] for e in episodes]
    quality = [truth[e] for e in episodes]
    tau = kendalltau(reward, quality).statistic
    # The bots' qualities cluster near the top, so most pairs are near-ties that no labeler
    # can order and tau over all pairs swings with which labeler saw which episode (0.6
    # typically, 0.25 in the worst runs). Pairs whose quality clearly differs (the wider
    # half of the gaps) must come out in the right order: chance is one half.
    pairs = [(i, j) for i in range(len(episodes)) for j in range(i + 1, len(episodes))]
    gaps = sorted(abs(quality[i] - quality[j]) for i, j in pairs)
    wide = [(i, j) for i, j in pairs if abs(quality[i] - quality[j]) >= gaps[len(gaps) // 2]]
    concordant = sum((reward[i] - reward[j]) * (quality[i] - quality[j]) > 0 for i, j in wide)
    assert concordant / len(wide) > 0.7, (concordant, len(wide), tau)
