"""The reward jobs over the real path: labels through the API, the job submitted through the
jobs API and run (in process, or by a real worker), R and tracks read back through the API
and from the artifact folder."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.rewards.models import EpisodeRating, RewardArtifact
from backend.rewards.ratings import Comparison, refit_bradley_terry, rescale
from sim_fleet.episode_reader import read_episode
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.workers.rewards_support import (
    TASK,
    compare,
    people,
    post,
    quality,
    recorded_episodes,
    rubric,
    submit_job,
)
from tests.workers.support import job_row, running_worker, start_worker, stop_worker, wait_for_job
from workers.rewards.artifact import artifact_id_for
from workers.rewards.job import run_refit_job, run_reward_job
from workers.runtime import run_job

PNGS = ("reward_distribution.png", "value_curves.png", "episode_track.png", "rating_ladder.png")


def _reward(http: httpx.Client, headers: dict[str, str], episode: str) -> dict[str, object]:
    res = http.get(f"/api/episodes/{episode}/reward", headers=headers)
    assert res.status_code == 200, res.text
    return dict(res.json())


def _ratings(http: httpx.Client, headers: dict[str, str]) -> dict[str, dict[str, object]]:
    res = http.get("/api/ratings", params={"task": TASK}, headers=headers)
    assert res.status_code == 200, res.text
    return {item["episode_id"]: item for item in res.json()["items"]}


def test_hand_labeled_episodes_get_the_reward_and_track_the_formulas_give(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    crew = people(db)
    first, second = recorded_episodes(db, settings, crew, 2)
    one, two = crew.labelers
    questions = rubric(http, one)
    yes = {q["key"]: True for q in questions["questions"]}
    # One labeler says the object did not end up in the tote: weight 2 of the rubric's 9,
    # and of subtask 2's 2.5.
    mcq_one = post(
        http,
        f"/api/episodes/{first}/labels/mcq",
        one,
        {"rubric_id": questions["id"], "answers": {**yes, "in_tote": False}},
    )
    mcq_two = post(
        http,
        f"/api/episodes/{first}/labels/mcq",
        two,
        {"rubric_id": questions["id"], "answers": yes},
    )
    quality(http, one, first, "good")
    quality(http, two, first, "medium")
    # Between frames (50 Hz), so each segment holds whole frames.
    cuts = [4.01, 8.01, 16.01]
    markers = [{"index": k, "t_s": t} for k, t in enumerate(cuts)]
    post(http, f"/api/episodes/{first}/labels/markers", one, {"markers": markers})
    quality(http, two, second, "good")
    post(http, f"/api/episodes/{second}/labels/thumbs", two, {"events": [{"t_s": 5.0, "up": True}]})
    compare(http, one, first, second, "left")
    online = _ratings(http, crew.supervisor)

    job = submit_job(http, crew.admin, "rewards", {"task": TASK, "refit": False})
    assert run_job(str(job["id"]), run_reward_job, settings) == "succeeded"
    done = http.get(f"/api/jobs/{job['id']}", headers=crew.admin).json()
    assert done["status"] == "succeeded" and done["result"]["rewarded"] == 2

    # R = mean of the kinds' scores (unit weights): MCQ averaged over the two labelers,
    # quality (10 + 5) / 2, the rescaled online rating.
    mcq = (mcq_one["payload"]["score"] + mcq_two["payload"]["score"]) / 2
    assert mcq_one["payload"]["score"] == pytest.approx(10 * (9.0 - 2.0) / 9.0)
    comparison = float(rescale(online[first]["mu"]))
    expected = (mcq + 7.5 + comparison) / 3
    got = _reward(http, crew.admin, first)
    assert got["reward"] == pytest.approx(expected)
    assert got["stale"] is False and got["weights_version"] == 1
    breakdown = got["breakdown"]
    assert isinstance(breakdown, dict)
    assert breakdown["scores"]["quality"] == {"score": 7.5, "labels": 2}
    assert breakdown["scores"]["comparison"]["labels"] == 1
    assert breakdown["markers"] == "labelers"

    # The track: recorded frames, Σ r_prog = R, Σ r = 2R − 10, and at each marker the
    # progress made is R times the subtasks' shares so far: MCQ subtask scores 10, 10 and
    # (2 + 10) / 2 = 6 (the second labeler saw it in the tote).
    track = got["track"]
    assert isinstance(track, dict) and track["dataset_id"] is None
    recorded = read_episode(settings.storage_dir / f"episodes/2025/02/03/{first}.mcap")
    np.testing.assert_allclose(track["t_s"], recorded.t_s)
    assert track["frame_index"] == list(range(recorded.frame_count))
    r_prog, r = np.array(track["r_prog"]), np.array(track["r"])
    assert r_prog.sum() == pytest.approx(expected)
    assert r.sum() == pytest.approx(2 * expected - 10)
    progress = np.cumsum(r_prog)
    t = np.array(track["t_s"])
    for cut, share in zip(cuts, (10 / 26, 20 / 26, 1.0), strict=True):
        made = progress[int(np.searchsorted(t, cut)) - 1]  # every frame before the cut
        assert made == pytest.approx(expected * share, abs=1e-6)
    assert np.all(r_prog >= 0)

    # The second episode: no markers, one thumb up: uniform progress plus a bump at 5 s.
    other = _reward(http, crew.admin, second)
    assert other["reward"] == pytest.approx((10 + float(rescale(online[second]["mu"]))) / 2)
    assert other["breakdown"]["markers"] == "none"  # type: ignore[index]
    track2 = other["track"]
    assert isinstance(track2, dict)
    times, prog = np.array(track2["t_s"]), np.array(track2["r_prog"])
    assert prog[np.searchsorted(times, 5.0)] > 1.5 * prog[np.searchsorted(times, 15.0)]

    # The artifact: one folder with the parquet, the manifest and the plots.
    [artifact] = db.scalars(select(RewardArtifact)).all()
    folder = settings.storage_dir / artifact.path
    table = pq.read_table(folder / "rewards.parquet")
    assert table.column_names == ["episode_id", "frame_index", "t_s", "r_prog", "r"]
    assert sorted(set(table["episode_id"].to_pylist())) == sorted([first, second])
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["weights"] == {
        "version": 1,
        "weights": {"mcq": 1.0, "comparison": 1.0, "quality": 1.0},
    }
    by_episode = {e["episode_id"]: e for e in manifest["episodes"]}
    assert by_episode[first]["labels"]["mcq"] == sorted([mcq_one["id"], mcq_two["id"]])
    assert by_episode[first]["R"] == pytest.approx(expected)
    for name in PNGS:
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    png = http.get(
        f"/api/reward-artifacts/{artifact.id}/files/value_curves.png", headers=crew.supervisor
    )
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    listed = http.get("/api/rewards", params={"task": TASK}, headers=crew.labelers[0]).json()
    assert listed["total"] == 2
    assert [item["reward"] for item in listed["items"]] == sorted(
        [expected, other["reward"]], reverse=True
    )

    # Who reads an episode's reward: staff and its own tutor; another tutor gets a 404.
    assert _reward(http, crew.tutor, first)["reward"] == pytest.approx(expected)
    stranger = bearer(token_for(db, make_user(db, "tutor")))
    assert http.get(f"/api/episodes/{first}/reward", headers=stranger).status_code == 404


def test_weight_edits_change_rewards_only_through_a_new_version_and_a_rerun(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    crew = people(db)
    [episode, other] = recorded_episodes(db, settings, crew, 2)
    one, two = crew.labelers
    quality(http, one, episode, "good")
    quality(http, two, episode, "bad")
    compare(http, one, episode, other, "left")
    job = submit_job(http, crew.admin, "rewards", {"task": TASK})
    run_job(str(job["id"]), run_reward_job, settings)
    before = _reward(http, crew.admin, episode)
    comparison = before["breakdown"]["scores"]["comparison"]["score"]  # type: ignore[index]
    assert before["reward"] == pytest.approx((5.0 + comparison) / 2)

    url = f"/api/tasks/{TASK}/reward-weights"
    bad = http.post(url, headers=crew.admin, json={"mcq": 0, "comparison": 0, "quality": 0})
    assert bad.status_code == 422
    assert (
        http.post(
            url, headers=crew.supervisor, json={"mcq": 1, "comparison": 1, "quality": 1}
        ).status_code
        == 403
    )
    assert http.get(url, headers=crew.labelers[0]).json()["version"] == 1

    res = http.post(url, headers=crew.admin, json={"mcq": 1, "comparison": 0, "quality": 3})
    assert res.status_code == 201, res.text
    assert res.json()["version"] == 2
    assert [v["version"] for v in res.json()["versions"]] == [2, 1]
    assert res.json()["versions"][1]["weights"] == {"mcq": 1.0, "comparison": 1.0, "quality": 1.0}
    # Nothing moved yet: the reward keeps its version and says it is stale.
    now = _reward(http, crew.admin, episode)
    assert (now["reward"], now["weights_version"], now["stale"]) == (before["reward"], 1, True)

    job = submit_job(http, crew.admin, "rewards", {"task": TASK})
    run_job(str(job["id"]), run_reward_job, settings)
    after = _reward(http, crew.admin, episode)
    # Quality alone counts now (comparison weighs 0, no MCQ label).
    assert (after["reward"], after["weights_version"], after["stale"]) == (5.0, 2, False)


def test_rating_refit_replaces_online_ratings_with_bradley_terry(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    crew = people(db, labelers=3)
    a, b, c = recorded_episodes(db, settings, crew, 3)
    judged = [(a, b, "left"), (b, c, "left"), (a, c, "left"), (c, a, "right"), (b, a, "tie")]
    for who, (left, right, winner) in zip(crew.labelers * 2, judged, strict=False):
        compare(http, who, left, right, winner)
    online = _ratings(http, crew.supervisor)
    assert {item["method"] for item in online.values()} == {"online"}

    job = submit_job(http, crew.admin, "rating_refit", {"task": TASK})
    assert run_job(str(job["id"]), run_refit_job, settings) == "succeeded"
    refit = _ratings(http, crew.supervisor)
    assert {item["method"] for item in refit.values()} == {"bt"}
    expected = refit_bradley_terry(
        [Comparison(left, right, winner) for left, right, winner in judged],  # type: ignore[arg-type]
        anchor={e: float(online[e]["mu"]) for e in online},  # type: ignore[arg-type]
    )
    for episode, rating in expected.items():
        assert refit[episode]["mu"] == pytest.approx(rating.mu, abs=1e-3)
        assert refit[episode]["sigma"] == pytest.approx(rating.sigma, abs=1e-3)
    assert [e for e in refit] == sorted(expected, key=lambda e: -expected[e].mu)
    assert refit[a]["comparisons"] == 4
    # Online updates go on from the re-fit values.
    compare(http, crew.labelers[2], c, b, "left")
    moved = _ratings(http, crew.supervisor)
    assert moved[c]["method"] == "online" and moved[c]["mu"] > refit[c]["mu"]
    assert moved[a]["method"] == "bt"


def test_a_reward_job_killed_mid_run_still_yields_exactly_one_artifact(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    crew = people(db)
    episodes = recorded_episodes(db, settings, crew, 24, seed=1)
    for k, episode in enumerate(episodes):
        quality(http, crew.labelers[k % 2], episode, ("good", "medium", "bad")[k % 3])
    # Jobs go stale fast here, so the reconciler of the next worker notices the dead one soon.
    fast = {"DFACTORY_JOB_STALE_AFTER_S": "3", "DFACTORY_JOB_RECONCILE_INTERVAL_S": "0.5"}
    first = start_worker(settings, **fast)
    try:
        job_id = str(submit_job(http, crew.admin, "rewards", {"task": TASK})["id"])
        deadline = time.monotonic() + 30
        while job_row(db, job_id).progress == 0.0:
            assert time.monotonic() < deadline, "the job never got going"
            time.sleep(0.01)
    finally:
        stop_worker(first, signal.SIGKILL)
    killed = job_row(db, job_id)
    assert (killed.status, killed.attempts) == ("running", 1), "killed mid-job"
    assert db.scalar(select(func.count()).select_from(RewardArtifact)) == 0
    rewards_dir = settings.artifacts_dir / "rewards"
    ours = artifact_id_for(job_id)
    assert [p.name for p in rewards_dir.iterdir()] == [f".staging-{ours}-1"]

    with running_worker(settings, **fast):
        done = wait_for_job(http, job_id, crew.admin)
    assert done["status"] == "succeeded", done
    assert done["attempts"] >= 2
    db.expire_all()
    # The labels' own debounced job may have run too; this job made exactly one artifact.
    [artifact] = db.scalars(select(RewardArtifact).where(RewardArtifact.job_id == job_id)).all()
    assert artifact.id == ours and artifact.episode_count == 24
    assert Path(artifact.path).name == ours
    assert not [p for p in os.listdir(rewards_dir) if ours in p and p != ours]
    table = pq.read_table(settings.storage_dir / artifact.path / "rewards.parquet")
    assert len(set(table["episode_id"].to_pylist())) == 24


def test_label_changes_mark_rewards_stale_and_the_debounced_job_runs_again(
    db: Session, settings: Settings
) -> None:
    debounce = {"reward_debounce_s": 1.0}
    with (
        ApiServer(settings.model_copy(update=debounce)) as api,
        httpx.Client(base_url=api.url, timeout=10) as http,
        running_worker(settings),
    ):
        crew = people(db, labelers=3)
        [episode, _] = recorded_episodes(db, settings, crew, 2)
        quality(http, crew.labelers[0], episode, "good")
        fresh = _reward(http, crew.admin, episode)
        assert (fresh["reward"], fresh["stale"]) == (None, True)
        deadline = time.monotonic() + 60
        while (got := _reward(http, crew.admin, episode))["stale"]:
            assert time.monotonic() < deadline, "the debounced job did not run"
            time.sleep(0.2)
        assert got["reward"] == 10.0

        # Two labels within the window: stale at once, one more job, then the new R.
        quality(http, crew.labelers[1], episode, "bad")
        quality(http, crew.labelers[2], episode, "medium")
        now = _reward(http, crew.admin, episode)
        assert (now["reward"], now["stale"]) == (10.0, True)
        deadline = time.monotonic() + 60
        while (got := _reward(http, crew.admin, episode))["stale"]:
            assert time.monotonic() < deadline, "the debounced job did not run again"
            time.sleep(0.2)
        assert got["reward"] == pytest.approx(5.0)
        jobs = http.get("/api/jobs", params={"kind": "rewards"}, headers=crew.admin).json()
        assert jobs["total"] == 2
        assert {j["params"]["trigger"] for j in jobs["items"]} == {"labels changed"}
        assert {j["status"] for j in jobs["items"]} == {"succeeded"}
    assert db.scalar(select(func.count()).select_from(EpisodeRating)) == 0
