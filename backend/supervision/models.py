"""Supervision tables: needs-help alarms and supervisor interventions.

- ``alarm``: one row per ``needs_help`` event of a policy episode (the shard raises at most
  one per episode and reason): the robot, the episode, the detector's reason and detail,
  its urgency, when it was raised and when (and by whom) it was resolved: taken over by a
  supervisor, or its episode ended.
- ``intervention``: one row per takeover: the episode, the supervisor, the teleop session
  they drove it with, the alarm or reason behind it, the wall-clock start and end, the
  episode times in [s] of both (written back from the shard's ``intervention`` events) and
  the hand-back's action (``resume`` or ``end``). Two supervisors never hold one robot: the
  takeover's teleop session falls under ``teleop_session``'s one-active-session-per-robot
  index.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import JSON, Float, ForeignKey, Integer, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from backend.db import Base, UTCDateTime, utcnow


class Alarm(Base):
    __tablename__ = "alarm"
    # A re-delivered event changes nothing: one alarm per episode and reason.
    __table_args__ = (UniqueConstraint("episode_id", "reason"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("robot.id"), index=True)
    episode_id: Mapped[str] = mapped_column(String(36), index=True)
    reason: Mapped[str] = mapped_column(String(32))
    detail: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    # Higher is more urgent (the detector's scale, 0 to 1).
    urgency: Mapped[float] = mapped_column(Float, default=0.0)
    # Episode time of the alarm in [s].
    t_s: Mapped[float] = mapped_column(Float, default=0.0)
    raised_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
    resolved_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True, index=True)
    resolved_by: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), nullable=True
    )
    # "taken over" or "episode ended".
    resolution: Mapped[str | None] = mapped_column(String(32), nullable=True)


class Intervention(Base):
    __tablename__ = "intervention"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[str] = mapped_column(String(36), index=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("robot.id"), index=True)
    supervisor_id: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), nullable=True, index=True
    )
    session_id: Mapped[str] = mapped_column(String(36), unique=True)
    alarm_id: Mapped[int | None] = mapped_column(
        ForeignKey("alarm.id", ondelete="SET NULL"), nullable=True
    )
    reason: Mapped[str] = mapped_column(String(200), default="")
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # Episode times in [s] of the start and end events in the episode file.
    start_t_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    end_t_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    # "resume" or "end"; None while the supervisor holds the robot.
    action: Mapped[str | None] = mapped_column(String(16), nullable=True)
