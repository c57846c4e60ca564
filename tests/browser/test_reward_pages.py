"""The reward charts in Chromium: /rewards draws a task's distribution of R, its rating
ladder, progress curves with the thumbs they got and one episode's track; the replay page
shows an episode's track under its timeline.

Real API and Redis. The rewards, ratings and the artifact holding the tracks are written
here as the reward job would leave them (rows and a ``rewards.parquet``), so every bar and
point is known.
"""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.episodes.models import Episode
from backend.jobs.models import Job, JobKind, JobStatus
from backend.rewards.models import EpisodeRating, EpisodeReward, RewardArtifact
from sim_fleet.episode_reader import read_episode
from tests.backend.replay.episodes import recorded_episode
from tests.browser.helpers import log_in
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer
from workers.rewards.artifact import EpisodeTrack, write_rewards_parquet

pytestmark = pytest.mark.browser

# Eleven rewarded episodes; per unit of R: 1, 1, 0, 2, 0, 3, 0, 1, 1, 2 (R 10 in the last).
REWARDS = [0.5, 1.2, 3.3, 3.7, 5.0, 5.5, 5.9, 7.1, 8.8, 9.9, 10.0]
HISTOGRAM = [1, 1, 0, 2, 0, 3, 0, 1, 1, 2]
TRACKED = (3.3, 7.1, 10.0)  # the episodes whose track the artifact holds
RATED = {3.3: (-1.0, 0.8), 5.0: (0.0, 1.2), 7.1: (0.6, 0.5), 8.8: (1.1, 0.4), 9.9: (2.0, 0.9)}
FRAMES = 200
FPS = 50.0


def _track(episode_id: str, reward: float, t_s: np.ndarray) -> EpisodeTrack:
    n = t_s.shape[0]
    r_prog = np.full(n, reward / n)
    r = r_prog - 10.0 / n
    r[-1] += reward
    return EpisodeTrack(episode_id, np.arange(n), t_s, r_prog, r)


def _artifact(
    db: Session, settings: Settings, task_id: int, tracks: list[EpisodeTrack]
) -> RewardArtifact:
    job = Job(id=uuid.uuid4().hex, kind=JobKind.rewards, status=JobStatus.succeeded)
    db.add(job)
    db.flush()
    artifact_id = uuid.uuid4().hex
    folder = Path("artifacts") / "rewards" / artifact_id
    (settings.storage_dir / folder).mkdir(parents=True)
    frames = write_rewards_parquet(settings.storage_dir / folder / "rewards.parquet", tracks)
    artifact = RewardArtifact(
        id=artifact_id,
        job_id=job.id,
        task_id=task_id,
        path=str(folder),
        episode_count=len(tracks),
        frame_count=frames,
        weights_version=1,
        manifest={},
    )
    db.add(artifact)
    db.flush()
    return artifact


def _reward(db: Session, episode_id: str, task_id: int, reward: float | None, **kw: Any) -> None:
    breakdown = {"scores": {"quality": {"score": reward, "labels": 2}}} if reward else None
    db.add(
        EpisodeReward(
            episode_id=episode_id,
            task_id=task_id,
            reward=reward,
            stale=reward is None,
            breakdown=breakdown,
            weights_version=1,
            **kw,
        )
    )


@pytest.fixture()
def task_rewards(
    api: ApiServer, db: Session, settings: Settings, http: httpx.Client
) -> dict[float, str]:
    """Episode ids by R, with ratings, an artifact and thumbs as described above."""
    tutor = make_user(db, "tutor", username="ada")
    lou = bearer(token_for(db, make_user(db, "labeler", username="lou")))
    make_user(db, "supervisor", username="sue")
    episodes = {r: make_episode(db, tutor_id=tutor.id, duration_s=FRAMES / FPS) for r in REWARDS}
    pending = make_episode(db, tutor_id=tutor.id)
    task_id = pending.task_id
    t_s = np.arange(FRAMES) / FPS
    artifact = _artifact(db, settings, task_id, [_track(episodes[r].id, r, t_s) for r in TRACKED])
    for r, episode in episodes.items():
        _reward(db, episode.id, task_id, r, artifact_id=artifact.id if r in TRACKED else None)
    _reward(db, pending.id, task_id, None)
    for r, (mu, sigma) in RATED.items():
        db.add(
            EpisodeRating(
                task_id=task_id, episode_id=episodes[r].id, mu=mu, sigma=sigma, comparisons=4
            )
        )
    db.commit()
    events = [{"t_s": 1.0, "up": True}, {"t_s": 2.5, "up": False}]
    res = http.post(
        f"/api/episodes/{episodes[7.1].id}/labels/thumbs", json={"events": events}, headers=lou
    )
    assert res.status_code == 201, res.text
    return {r: e.id for r, e in episodes.items()}


def _open(
    browser: Browser, api: ApiServer, path: str, ready: str = "body[data-ready]"
) -> tuple[Page, list[str]]:
    page = log_in(browser, api, "sue")
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(f"{api.url}{path}")
    expect(page.locator(ready)).to_be_attached()
    return page, errors


def _charts(page: Page) -> dict[str, Any]:
    return dict(
        page.evaluate(
            """() => {
              const { charts } = window.dfactoryRewards;
              const curves = charts.curves.curves || [];
              return {
                counts: charts.histogram.counts,
                bars: charts.histogram.bars.filter((b) => b && b.height > 0).length,
                ladder: charts.ladder.plot ? charts.ladder.plot.data[1] : null,
                whiskers: charts.ladder.whiskers.length,
                curves: curves.map((c) => c.y[c.y.length - 1]),
                marks: charts.curves.marks.map((m) => m.up),
                track: charts.track.plot ? charts.track.plot.data.map((d) => d.length) : null,
              };
            }"""
        )
    )


def test_a_supervisor_reads_a_tasks_distribution_ladder_curves_and_one_track(
    browser: Browser, api: ApiServer, task_rewards: dict[float, str]
) -> None:
    page, errors = _open(browser, api, "/rewards")
    expect(page.locator("#nav a[href='/rewards']")).to_have_text("Rewards")
    # The thumbs given above made the 7.1 episode's R stale.
    expect(page.locator("#summary")).to_have_text(
        "pick_place: 11 episodes with an R · 1 stale · 1 waiting for a first R"
    )
    charts = _charts(page)
    assert charts["counts"] == HISTOGRAM
    assert charts["bars"] == 7  # the bins with episodes
    # The ladder: five rated episodes, strongest first, 10 · σ(mu), each with its interval.
    expected = [10 / (1 + np.exp(-mu)) for mu, _ in sorted(RATED.values(), reverse=True)]
    assert charts["ladder"] == pytest.approx(expected)
    assert charts["whiskers"] == 5
    # Three tracks among the eleven: each progress curve ends at its R; the 7.1 episode's
    # two thumbs are marked up then down.
    assert sorted(charts["curves"]) == pytest.approx(sorted(TRACKED))
    assert charts["marks"] == [True, False]
    expect(page.locator("#curves-count")).to_have_text("3")
    expect(page.locator("#curves-note")).to_contain_text("8 without a track yet")
    # The episode picked first is the middle one by R (5.5), which has no track.
    expect(page.locator("#track-empty")).to_have_text("This episode has no reward track yet.")

    page.select_option("#episode", task_rewards[7.1])
    expect(page.locator("#episode-facts")).to_contain_text("R 7.10")
    expect(page.locator("#episode-facts")).to_contain_text(f"{FRAMES} frames")
    expect(page.locator("#replay-link")).to_have_attribute(
        "href", f"/episodes/{task_rewards[7.1]}/replay"
    )
    page.wait_for_function("() => window.dfactoryRewards.charts.track.plot !== null")
    # t_s, r_prog and r, one value a frame.
    assert _charts(page)["track"] == [FRAMES, FRAMES, FRAMES]
    assert f"episode={task_rewards[7.1]}" in page.url

    # The link from elsewhere (the replay page) opens one episode directly.
    direct, direct_errors = _open(
        browser, api, f"/rewards?task=pick_place&episode={task_rewards[10.0]}"
    )
    expect(direct.locator("#episode")).to_have_value(task_rewards[10.0])
    direct.wait_for_function("() => window.dfactoryRewards.charts.track.plot !== null")
    assert errors == [] and direct_errors == []


def test_the_replay_page_draws_the_episodes_reward_track_under_its_timeline(
    browser: Browser, api: ApiServer, db: Session, settings: Settings
) -> None:
    make_user(db, "supervisor", username="sue")
    recorded = recorded_episode(db, settings.storage_dir, None, duration_s=1.0).file
    t_s = read_episode(recorded.path).t_s
    episode = db.get(Episode, recorded.episode_id)
    assert episode is not None
    artifact = _artifact(db, settings, episode.task_id, [_track(episode.id, 6.0, t_s)])
    _reward(db, episode.id, episode.task_id, 6.0, artifact_id=artifact.id)
    db.commit()

    page, errors = _open(browser, api, f"/episodes/{episode.id}/replay", ready="#timeline svg")
    page.wait_for_function("() => window.dfactoryReplay?.reward?.plot")
    expect(page.locator("#reward-panel")).to_be_visible()
    expect(page.locator("#reward-title")).to_contain_text("Reward R 6.00")
    expect(page.locator("#reward-link")).to_have_attribute(
        "href", f"/rewards?task=pick_place&episode={episode.id}"
    )
    frames = page.evaluate("() => window.dfactoryReplay.reward.plot.data[0].length")
    assert frames == t_s.shape[0]
    # The cursor follows the player.
    page.keyboard.press("End")
    page.wait_for_function(
        """() => {
          const { reward, player } = window.dfactoryReplay;
          return player.currentTime > 0.5 && Math.abs(reward.t - player.currentTime) < 1e-9;
        }"""
    )
    # A blind replay (a comparison's) shows no reward.
    page.goto(f"{api.url}/episodes/{episode.id}/replay?blind=true")
    page.wait_for_function("() => window.dfactoryReplay?.player.timing.firstFrameMs > 0")
    page.wait_for_timeout(300)
    expect(page.locator("#reward-panel")).to_be_hidden()
    assert errors == []
