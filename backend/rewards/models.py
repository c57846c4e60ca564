"""Reward tables: episode ratings, versioned fusion weights, the latest R per episode, and
the registry of reward artifacts.

- ``rating``: one row per compared episode, its strength ``mu`` and standard error
  ``sigma`` in logits (``backend.rewards.ratings``). Moved online on every comparison
  submit (``method`` "online"), overwritten by a batch re-fit (``method`` "bt").
  ``revision`` counts the changes, so a re-fit never overwrites an online update it did not
  see.
- ``reward_weights``: the fusion weights of a task, one row per version; the current one
  is the highest. A task without a row has the unit weights as version 1.
- ``episode_reward``: the latest R of an episode, its breakdown and the weights version and
  labels it came from. A label submit marks it stale and bumps ``revision`` in the same
  transaction (the row is created then, R still null); a reward job clears ``stale`` only
  where ``revision`` is still the one it read, so a label that arrived while it ran keeps
  the row stale.
- ``reward_artifact``: one row per published reward artifact folder, written by exactly
  one job (``job_id`` is unique), as ``dataset`` is for datasets.
"""

from __future__ import annotations

import datetime as dt
import enum
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    Float,
    ForeignKey,
    Integer,
    String,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column

from backend.db import Base, UTCDateTime, utcnow


class RatingMethod(enum.StrEnum):
    online = "online"
    bt = "bt"


class EpisodeRating(Base):
    """An episode's rating from the comparisons it took part in, in logits."""

    __tablename__ = "rating"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id", ondelete="CASCADE"), index=True)
    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episode.id", ondelete="CASCADE"), unique=True
    )
    mu: Mapped[float] = mapped_column(Float)
    sigma: Mapped[float] = mapped_column(Float)
    # Current comparisons the episode takes part in (any labeler).
    comparisons: Mapped[int] = mapped_column(Integer, default=0)
    method: Mapped[str] = mapped_column(String(8), default=RatingMethod.online)
    revision: Mapped[int] = mapped_column(Integer, default=0)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class RewardWeights(Base):
    """One version of a task's fusion weights ``{mcq, comparison, quality}`` (each ≥ 0)."""

    __tablename__ = "reward_weights"
    __table_args__ = (
        UniqueConstraint("task_id", "version", name="uq_reward_weights_task_id_version"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id", ondelete="CASCADE"), index=True)
    version: Mapped[int] = mapped_column(Integer)
    weights: Mapped[dict[str, float]] = mapped_column(JSON)
    # None for the seeded unit weights.
    created_by: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), nullable=True
    )
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class RewardArtifact(Base):
    """A published ``artifacts/rewards/{id}/`` folder: rewards.parquet, manifest.json and
    the plots."""

    __tablename__ = "reward_artifact"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("job.id"), unique=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id"), index=True)
    # Set when the track follows a dataset's selected frames; None: the recorded frames.
    dataset_id: Mapped[str | None] = mapped_column(
        ForeignKey("dataset.id", ondelete="SET NULL"), nullable=True, index=True
    )
    # Folder relative to the storage dir: artifacts/rewards/{id}.
    path: Mapped[str] = mapped_column(String(512))
    episode_count: Mapped[int] = mapped_column(Integer)
    frame_count: Mapped[int] = mapped_column(Integer)
    weights_version: Mapped[int] = mapped_column(Integer)
    # The manifest's summary: parameters, weights, counts, the label snapshot's hash (the
    # label ids themselves are in the folder's manifest.json).
    manifest: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)


class EpisodeReward(Base):
    """The latest terminal reward R of one episode; the per-frame track is in the artifact."""

    __tablename__ = "episode_reward"

    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episode.id", ondelete="CASCADE"), primary_key=True
    )
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id", ondelete="CASCADE"), index=True)
    # R in [0, 10]; None until a reward job computed it (or when no kind that scores is
    # labeled: thumbs and markers alone shape a track but give no R).
    reward: Mapped[float | None] = mapped_column(Float, nullable=True)
    # {"scores": {kind: {"score", "labels"}}, "weights": {kind: w}}.
    breakdown: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    weights_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # sha256 of the episode's current label ids the reward was computed from.
    snapshot_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    artifact_id: Mapped[str | None] = mapped_column(
        ForeignKey("reward_artifact.id", ondelete="SET NULL"), nullable=True, index=True
    )
    computed_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    stale: Mapped[bool] = mapped_column(Boolean, default=True, index=True)
    # Label (and weight) changes seen; a job publishes "not stale" only for the one it read.
    revision: Mapped[int] = mapped_column(Integer, default=0)
    changed_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
