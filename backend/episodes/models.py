"""The ``episode`` table: one row per recorded MCAP file."""

from __future__ import annotations

import datetime as dt
import enum

from sqlalchemy import JSON, BigInteger, Float, ForeignKey, Integer, String
from sqlalchemy.orm import Mapped, mapped_column

from backend.db import Base, UTCDateTime, utcnow


class EpisodeMode(enum.StrEnum):
    teleop = "teleop"
    policy = "policy"
    supervised = "supervised"


class EpisodeStatus(enum.StrEnum):
    recording = "recording"
    finished = "finished"
    recovered = "recovered"
    failed = "failed"
    discarded = "discarded"


class Episode(Base):
    __tablename__ = "episode"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("robot.id"), index=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id"), index=True)
    tutor_id: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), nullable=True, index=True
    )
    mode: Mapped[str] = mapped_column(String(16), default=EpisodeMode.teleop)
    status: Mapped[str] = mapped_column(String(16), default=EpisodeStatus.recording, index=True)
    outcome: Mapped[str | None] = mapped_column(String(16), nullable=True)
    seed: Mapped[int] = mapped_column(BigInteger, default=0)
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # Path relative to the storage dir; never built from client input.
    file_path: Mapped[str | None] = mapped_column(String(512), nullable=True)
    bytes: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    frame_count: Mapped[int] = mapped_column(Integer, default=0)
    # path_length_m, mean_ee_speed_m_s, p95_ee_speed_m_s, idle_fraction, subtask marker times.
    summary: Mapped[dict[str, object]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    deleted_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # Admin trim window in [s] of episode time; the file itself is never rewritten.
    trim_start_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    trim_end_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    session_id: Mapped[str | None] = mapped_column(String(36), nullable=True, index=True)
    # A policy episode's policy (by id; policies are retired, never deleted) and the
    # version of its checkpoint that ran.
    policy_id: Mapped[str | None] = mapped_column(String(36), nullable=True, index=True)
    policy_version: Mapped[str | None] = mapped_column(String(64), nullable=True)


class SubtaskMarker(Base):
    """A subtask completion: pressed by the tutor or detected from the sim state."""

    __tablename__ = "subtask_marker"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episode.id", ondelete="CASCADE"), index=True
    )
    name: Mapped[str | None] = mapped_column(String(64), nullable=True)
    index: Mapped[int] = mapped_column(Integer, default=0)
    t_s: Mapped[float] = mapped_column(Float)
    source: Mapped[str] = mapped_column(String(16), default="tutor")
