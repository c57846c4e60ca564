"""Recorded episodes for the replay tests.

Recording runs the real simulator and recorder (``backend.replay.recording``: a scripted
expert, about 0.1 s of CPU per simulated second), so the files are the fleet's; each is
registered as the fleet's events register one.
"""

from __future__ import annotations

import datetime as dt
import uuid
from pathlib import Path

from sqlalchemy.orm import Session

from backend.replay.recording import ScriptedEpisode, record_scripted_episode, register_episode

STARTED_AT = dt.datetime(2026, 1, 5, 9, 30, tzinfo=dt.UTC)
INTERVENTION_S = (1.0, 1.5)


def recorded_episode(
    db: Session,
    storage_dir: Path,
    tutor_id: int | None,
    *,
    duration_s: float = 4.0,
    camera_hz: float = 10.0,
    seed: int = 1,
    episode_id: str | None = None,
) -> ScriptedEpisode:
    """A registered pick-and-place episode by ``tutor_id`` with a head camera and one
    intervention (1.0–1.5 s), solved by the expert at twice the nominal speed."""
    episode = record_scripted_episode(
        storage_dir,
        episode_id or uuid.uuid4().hex,
        task="pick_place",
        duration_s=duration_s,
        speed=2.0,
        seed=seed,
        tutor_id=tutor_id,
        camera_hz=camera_hz,
        intervention_s=INTERVENTION_S,
        started_at=STARTED_AT,
    )
    register_episode(db, storage_dir, episode)
    db.commit()
    return episode
