"""Queue tables: ``queue_entry`` (a tutor waiting) and ``teleop_session`` (a tutor on a robot)."""

from __future__ import annotations

import datetime as dt
import enum

from sqlalchemy import JSON, ForeignKey, Index, Integer, String, text
from sqlalchemy.orm import Mapped, mapped_column

from backend.db import Base, UTCDateTime, utcnow


class QueueStatus(enum.StrEnum):
    waiting = "waiting"
    assigned = "assigned"
    left = "left"
    expired = "expired"


class SessionStatus(enum.StrEnum):
    active = "active"
    ended = "ended"


class QueueEntry(Base):
    __tablename__ = "queue_entry"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("user.id", ondelete="CASCADE"), index=True)
    # Task names the tutor accepts; empty means any task.
    tasks: Mapped[list[str]] = mapped_column(JSON, default=list)
    status: Mapped[str] = mapped_column(String(16), default=QueueStatus.waiting, index=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    assigned_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # Set while the tutor's socket is gone; the place is kept for the grace period.
    disconnected_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    session_id: Mapped[str | None] = mapped_column(String(36), nullable=True)


class TeleopSession(Base):
    __tablename__ = "teleop_session"
    # One active session per robot, kept by the database itself: two matcher passes that
    # overlap (a lock that expired mid-pass) cannot both give a robot away.
    __table_args__ = (
        Index(
            "uq_teleop_session_active_robot",
            "robot_id",
            unique=True,
            sqlite_where=text("status = 'active'"),
            postgresql_where=text("status = 'active'"),
        ),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("user.id", ondelete="CASCADE"), index=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("robot.id"), index=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id"))
    status: Mapped[str] = mapped_column(String(16), default=SessionStatus.active, index=True)
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    end_reason: Mapped[str | None] = mapped_column(String(64), nullable=True)
    episodes: Mapped[int] = mapped_column(Integer, default=0)
