"""Fleet tables: ``robot`` (one row per simulated robot) and ``task`` (the task catalog)."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import JSON, Boolean, Float, Integer, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from backend.db import Base, UTCDateTime, utcnow

# A fault reason is cut to this many characters (an exception text can be long).
FAULT_REASON_CHARS = 500


class Robot(Base):
    __tablename__ = "robot"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    shard: Mapped[int] = mapped_column(Integer, default=0)
    maintenance: Mapped[bool] = mapped_column(Boolean, default=False)
    # Task names this robot may run; empty means every task.
    allowed_tasks: Mapped[list[str]] = mapped_column(JSON, default=list)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    last_seen_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # The shard's last ``fault`` event for this robot: when, and the reason it gave.
    last_fault_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    last_fault_reason: Mapped[str | None] = mapped_column(String(FAULT_REASON_CHARS), nullable=True)


class Task(Base):
    __tablename__ = "task"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    title: Mapped[str] = mapped_column(String(128))
    instructions: Mapped[str] = mapped_column(Text, default="")
    subtasks: Mapped[list[str]] = mapped_column(JSON, default=list)
    # Multiple-choice rubric: [{"question": str, "weight": float, "subtask": int | None}].
    rubric: Mapped[list[dict[str, object]]] = mapped_column(JSON, default=list)
    nominal_duration_s: Mapped[float] = mapped_column(Float, default=30.0)
    arms: Mapped[int] = mapped_column(Integer, default=1)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
