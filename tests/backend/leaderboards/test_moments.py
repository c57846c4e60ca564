"""Fumbles on the tutor leaderboard, counted from the recorded files of bot demonstrations
(whose pilots know how often they fumbled), kept on disk and counted within a budget."""

from __future__ import annotations

import datetime as dt
import uuid

import httpx
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.episodes.ingest import apply_event
from backend.episodes.models import Episode
from backend.leaderboards.moments import MomentStore
from bots.demonstrations import Demonstration, record_demonstration
from bots.style import OperatorStyle
from sim_fleet.world import World
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer

CLUMSY = OperatorStyle(speed=1.5, regrasp_probability=0.3, failure_probability=0.0)


def _demonstrations(db: Session, settings: Settings, tutor_id: int) -> list[Demonstration]:
    world = World(1, control_hz=50.0)
    demos = []
    for seed in range(3):
        demo = record_demonstration(
            world,
            settings.storage_dir,
            uuid.uuid4().hex,
            "pick_place",
            CLUMSY,
            seed=seed,
            tutor_id=tutor_id,
            started_at=dt.datetime.now(dt.UTC) - dt.timedelta(hours=1 + seed),
        )
        apply_event(db, settings.storage_dir, "episode_started", demo.started)
        apply_event(db, settings.storage_dir, "episode_finished", demo.finished)
        db.commit()
        demos.append(demo)
    assert sum(d.fumbles for d in demos) > 0, "no seed fumbled: the test checks nothing"
    return demos


def test_the_leaderboard_counts_each_episodes_fumbles_from_its_file(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    tutor = make_user(db, "tutor", username="ada")
    demos = _demonstrations(db, settings, tutor.id)
    make_episode(db, tutor_id=tutor.id)  # no file: its fumbles are unknown
    res = http.get("/api/leaderboards/tutors", headers=bearer(token_for(db, tutor)))
    assert res.status_code == 200, res.text
    [row] = res.json()["rows"]
    assert (row["episodes"], row["fumble_episodes"]) == (4, 3)
    assert row["fumbles_per_episode"] == pytest.approx(sum(d.fumbles for d in demos) / 3)
    # The demonstrations ran outside any teleop session: their own length is the time at a
    # robot, with the file-less episode's 10 s.
    lengths = sum(float(d.finished["duration_s"]) for d in demos) + 10.0
    assert row["teleop_hours"] == pytest.approx(lengths / 3600, rel=0.02)


def test_counts_are_kept_on_disk_and_new_ones_wait_for_the_budget(
    db: Session, settings: Settings
) -> None:
    tutor = make_user(db, "tutor")
    demos = _demonstrations(db, settings, tutor.id)
    episodes = list(db.scalars(select(Episode).order_by(Episode.started_at)))
    by_id = {d.episode_id: d.fumbles for d in demos}

    # Nothing counted yet and no time to count: nothing known.
    store = MomentStore(settings.storage_dir, settings.artifacts_dir)
    assert store.counts(episodes, budget_s=0.0) == {}
    assert store.counted == 0
    found = store.counts(episodes)
    assert {k: v.fumbles for k, v in found.items()} == by_id
    assert store.counted == 3
    # Another process finds them on disk without reading a file again.
    again = MomentStore(settings.storage_dir, settings.artifacts_dir)
    assert {k: v.fumbles for k, v in again.counts(episodes, budget_s=0.0).items()} == by_id
    assert again.counted == 0

    # A damaged file is unknown, and not read again.
    broken = episodes[0]
    path = settings.storage_dir / str(broken.file_path)
    path.write_bytes(b"not an episode")
    broken.sha256 = "0" * 64
    db.commit()
    fresh = MomentStore(settings.storage_dir, settings.artifacts_dir)
    assert broken.id not in fresh.counts(episodes)
    assert fresh.counted == 1
    assert broken.id not in MomentStore(settings.storage_dir, settings.artifacts_dir).counts(
        episodes, budget_s=0.0
    )
