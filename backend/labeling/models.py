"""Labeling tables: rubrics, per-task label targets, one table per label kind, gold labels.

Every label row has ``superseded_at``: NULL for the labeler's current label of that kind on
that episode (or unordered pair); a second label sets it on the first, so history is kept.
A partial unique index holds at most one current label per labeler and item, so two racing
submissions cannot both stay current.
"""

from __future__ import annotations

import datetime as dt
import enum
from typing import Any

from sqlalchemy import (
    JSON,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, declared_attr, mapped_column

from backend.db import Base, UTCDateTime, utcnow

CURRENT = text("superseded_at IS NULL")


class LabelKind(enum.StrEnum):
    mcq = "mcq"
    quality = "quality"
    thumbs = "thumbs"
    markers = "markers"
    comparison = "comparison"


# Labels of these kinds belong to one episode; a comparison belongs to a pair.
EPISODE_KINDS = (LabelKind.mcq, LabelKind.quality, LabelKind.thumbs, LabelKind.markers)
# Targets per episode when an admin set none (comparison: comparisons per episode). A
# ranking needs many comparisons: with active pairing, 20 per episode rank 200 simulated
# episodes at Kendall τ about 0.8 (`dfactory bench ranking`, docs/experiments.md).
DEFAULT_TARGETS: dict[LabelKind, int] = {
    LabelKind.mcq: 2,
    LabelKind.quality: 2,
    LabelKind.thumbs: 1,
    LabelKind.markers: 1,
    LabelKind.comparison: 20,
}


class Rubric(Base):
    """One version of a task's multiple-choice rubric; the task's current one is the highest.

    ``questions``: ``[{"key", "text", "weight" > 0, "subtask": index into task.subtasks or
    None for the whole episode}]``, keys unique within the version.
    """

    __tablename__ = "rubric"
    __table_args__ = (UniqueConstraint("task_id", "version", name="uq_rubric_task_id_version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id", ondelete="CASCADE"), index=True)
    version: Mapped[int] = mapped_column(Integer)
    questions: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    # None for the seeded versions.
    created_by: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), nullable=True
    )
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class LabelTarget(Base):
    """How many current labels of ``kind`` each episode of the task should get (admin set)."""

    __tablename__ = "label_target"

    task_id: Mapped[int] = mapped_column(
        ForeignKey("task.id", ondelete="CASCADE"), primary_key=True
    )
    kind: Mapped[str] = mapped_column(String(16), primary_key=True)
    target: Mapped[int] = mapped_column(Integer)


class _Label:
    """Columns every label table has."""

    # Negative sort orders put these columns first in the tables.
    id: Mapped[int] = mapped_column(Integer, primary_key=True, sort_order=-2)
    labeler_id: Mapped[int] = mapped_column(ForeignKey("user.id"), index=True, sort_order=-1)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    superseded_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # Client-reported time on the item in [s], 0 to 3600.
    seconds_spent: Mapped[float | None] = mapped_column(Float, nullable=True)


class _EpisodeLabel(_Label):
    """A label of one episode; the queue counts current ones per episode."""

    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episode.id", ondelete="CASCADE"), sort_order=-1
    )

    @declared_attr.directive
    def __table_args__(cls) -> tuple[Index, ...]:
        name = cls.__tablename__  # type: ignore[attr-defined]
        return (
            Index(f"ix_{name}_episode_id_superseded_at", "episode_id", "superseded_at"),
            Index(
                f"uq_{name}_current",
                "episode_id",
                "labeler_id",
                unique=True,
                sqlite_where=CURRENT,
                postgresql_where=CURRENT,
            ),
        )


class McqLabel(_EpisodeLabel, Base):
    __tablename__ = "label_mcq"

    rubric_id: Mapped[int] = mapped_column(ForeignKey("rubric.id"), index=True)
    # {question key: yes?}, every key of that rubric version.
    answers: Mapped[dict[str, bool]] = mapped_column(JSON)
    # The weighted yes fraction × 10, in [0, 10] (backend.labeling.scoring).
    score: Mapped[float] = mapped_column(Float)


class QualityLabel(_EpisodeLabel, Base):
    __tablename__ = "label_quality"

    quality: Mapped[str] = mapped_column(String(8))  # good | medium | bad


class ThumbsLabel(_EpisodeLabel, Base):
    __tablename__ = "label_thumbs"

    # [{"t_s": episode time [s], "up": bool, "note": str}]: the whole set is one label.
    events: Mapped[list[dict[str, Any]]] = mapped_column(JSON)


class MarkerLabel(_EpisodeLabel, Base):
    __tablename__ = "label_marker"

    # The labeler's corrected set [{"index", "name", "t_s"}]; the tutor's and the
    # simulator's originals stay in ``subtask_marker``.
    markers: Mapped[list[dict[str, Any]]] = mapped_column(JSON)


class ComparisonLabel(_Label, Base):
    """A blind pairwise judgement of two episodes of one task."""

    __tablename__ = "label_comparison"
    __table_args__ = (
        Index(
            "uq_label_comparison_current",
            "pair_key",
            "labeler_id",
            unique=True,
            sqlite_where=CURRENT,
            postgresql_where=CURRENT,
        ),
    )

    task_id: Mapped[int] = mapped_column(ForeignKey("task.id"), index=True)
    left_episode_id: Mapped[str] = mapped_column(
        ForeignKey("episode.id", ondelete="CASCADE"), index=True
    )
    right_episode_id: Mapped[str] = mapped_column(
        ForeignKey("episode.id", ondelete="CASCADE"), index=True
    )
    # The unordered pair, "a|b" with a < b: a judgement of (x, y) and one of (y, x) are the
    # same item.
    pair_key: Mapped[str] = mapped_column(String(80))
    winner: Mapped[str] = mapped_column(String(8))  # left | right | tie


class GoldLabel(Base):
    """An admin's expected answer for an episode; labels of that kind are scored against it."""

    __tablename__ = "gold_label"
    __table_args__ = (
        Index(
            "uq_gold_label_current",
            "episode_id",
            "kind",
            unique=True,
            sqlite_where=CURRENT,
            postgresql_where=CURRENT,
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episode.id", ondelete="CASCADE"), index=True
    )
    kind: Mapped[str] = mapped_column(String(16))  # mcq | quality | thumbs | markers
    # The same shape as that kind's label payload.
    expected: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_by: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), nullable=True
    )
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    superseded_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)


EPISODE_LABEL_MODELS: dict[LabelKind, type[McqLabel | QualityLabel | ThumbsLabel | MarkerLabel]]
EPISODE_LABEL_MODELS = {
    LabelKind.mcq: McqLabel,
    LabelKind.quality: QualityLabel,
    LabelKind.thumbs: ThumbsLabel,
    LabelKind.markers: MarkerLabel,
}
