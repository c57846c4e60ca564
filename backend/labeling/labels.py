"""Submitting labels of the five kinds, and reading them back with the visibility rule.

A labeler's second label of a kind on the same episode (or the same unordered pair)
supersedes the first in the same transaction: the old row gets ``superseded_at``, the new
one is current, both are kept. Only current labels count for the queue and statistics.

Visibility: supervisors and admins read every label. A labeler reads other labelers'
labels of a kind on an episode only once they have a current label of that kind there
(comparisons: of that pair), so nobody is anchored by answers they have not given yet.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar, cast

from sqlalchemy import Select, func, or_, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.db import utcnow
from backend.episodes.models import Episode
from backend.fleet.models import Task
from backend.labeling import schemas as s
from backend.labeling.errors import invalid_field
from backend.labeling.models import (
    EPISODE_LABEL_MODELS,
    ComparisonLabel,
    LabelKind,
    MarkerLabel,
    McqLabel,
    QualityLabel,
    Rubric,
    ThumbsLabel,
)
from backend.labeling.pairing import pair_key
from backend.labeling.validation import (
    LabelItem,
    labelable_episode,
    marker_set,
    rubric_answers,
    thumbs_events,
)
from backend.rewards import updates as rewards
from kit.errors import Conflict, Forbidden

AnyLabel = McqLabel | QualityLabel | ThumbsLabel | MarkerLabel | ComparisonLabel
Row = TypeVar("Row", McqLabel, QualityLabel, ThumbsLabel, MarkerLabel, ComparisonLabel)


@dataclass(frozen=True)
class Reader:
    """Who reads labels: their user id, and whether they may read everyone's (QC)."""

    user_id: int
    sees_all: bool


# --- writing -------------------------------------------------------------------------------


def _labelable_by(db: Session, episode_id: str, labeler_id: int, field: str) -> LabelItem:
    item = labelable_episode(db, episode_id, field)
    if item.episode.tutor_id == labeler_id:
        raise Forbidden(
            f"you recorded episode {episode_id}; demonstrations are judged by others",
            detail={"expected": "an episode another tutor recorded"},
        )
    return item


def _replace_current(db: Session, row: Row, *same_item: Any) -> Row:
    """Supersede the labeler's current label of the item, then store ``row`` as current.

    Raises:
        Conflict: a label of the same item by the same labeler was stored at the same moment
            (the unique index on current labels refused the second); sending again works.
    """
    model = type(row)
    now = utcnow()
    prior = db.scalars(
        select(model)
        .where(model.labeler_id == row.labeler_id, model.superseded_at.is_(None), *same_item)
        .with_for_update()
    ).all()
    for old in prior:
        old.superseded_at = now
    row.created_at = now
    try:
        # The old row must be superseded before the new one meets the unique index.
        db.flush()
        db.add(row)
        db.flush()
    except IntegrityError as exc:
        raise Conflict(
            "another label of this item by you was stored at the same moment; send it again"
        ) from exc
    return row


def submit_mcq(
    db: Session, labeler_id: int, episode_id: str, body: s.McqLabelCreate
) -> s.McqLabelPublic:
    item = _labelable_by(db, episode_id, labeler_id, "path.episode_id")
    rubric, answers, score = rubric_answers(db, item.task, body)
    row = McqLabel(
        episode_id=episode_id,
        labeler_id=labeler_id,
        rubric_id=rubric.id,
        answers=answers,
        score=score,
        seconds_spent=body.seconds_spent,
    )
    _replace_current(db, row, McqLabel.episode_id == episode_id)
    rewards.labels_changed(db, item.task.id, item.task.name, [episode_id])
    return mcq_public(row, rubric.version)


def submit_quality(
    db: Session, labeler_id: int, episode_id: str, body: s.QualityLabelCreate
) -> s.QualityLabelPublic:
    item = _labelable_by(db, episode_id, labeler_id, "path.episode_id")
    row = QualityLabel(
        episode_id=episode_id,
        labeler_id=labeler_id,
        quality=body.quality,
        seconds_spent=body.seconds_spent,
    )
    _replace_current(db, row, QualityLabel.episode_id == episode_id)
    rewards.labels_changed(db, item.task.id, item.task.name, [episode_id])
    return quality_public(row)


def submit_thumbs(
    db: Session, labeler_id: int, episode_id: str, body: s.ThumbsLabelCreate
) -> s.ThumbsLabelPublic:
    item = _labelable_by(db, episode_id, labeler_id, "path.episode_id")
    row = ThumbsLabel(
        episode_id=episode_id,
        labeler_id=labeler_id,
        events=thumbs_events(body, item.duration_s),
        seconds_spent=body.seconds_spent,
    )
    _replace_current(db, row, ThumbsLabel.episode_id == episode_id)
    rewards.labels_changed(db, item.task.id, item.task.name, [episode_id])
    return thumbs_public(row)


def submit_markers(
    db: Session, labeler_id: int, episode_id: str, body: s.MarkersLabelCreate
) -> s.MarkersLabelPublic:
    item = _labelable_by(db, episode_id, labeler_id, "path.episode_id")
    row = MarkerLabel(
        episode_id=episode_id,
        labeler_id=labeler_id,
        markers=marker_set(item.task, body, item.duration_s),
        seconds_spent=body.seconds_spent,
    )
    _replace_current(db, row, MarkerLabel.episode_id == episode_id)
    rewards.labels_changed(db, item.task.id, item.task.name, [episode_id])
    return markers_public(row)


def submit_comparison(
    db: Session, labeler_id: int, body: s.ComparisonCreate
) -> s.ComparisonLabelPublic:
    left = _labelable_by(db, body.left_episode_id, labeler_id, "body.left_episode_id")
    right = _labelable_by(db, body.right_episode_id, labeler_id, "body.right_episode_id")
    if left.task.id != right.task.id:
        raise invalid_field(
            "body.right_episode_id",
            f"episode {body.right_episode_id} is of task {right.task.name!r} and "
            f"{body.left_episode_id} of {left.task.name!r}; comparisons stay within one task",
            expected=f"an episode of task {left.task.name}",
        )
    key = pair_key(body.left_episode_id, body.right_episode_id)
    row = ComparisonLabel(
        task_id=left.task.id,
        left_episode_id=body.left_episode_id,
        right_episode_id=body.right_episode_id,
        pair_key=key,
        winner=body.winner,
        labeler_id=labeler_id,
        seconds_spent=body.seconds_spent,
    )
    _replace_current(db, row, ComparisonLabel.pair_key == key)
    # Both episodes' ratings move now; their rewards wait for the debounced job.
    rewards.comparison_judged(
        db, left.task.id, row.left_episode_id, row.right_episode_id, row.winner
    )
    rewards.labels_changed(
        db, left.task.id, left.task.name, [row.left_episode_id, row.right_episode_id]
    )
    return comparison_public(row, left.task.name)


# --- as read -------------------------------------------------------------------------------


def _base(row: AnyLabel) -> dict[str, Any]:
    return {
        "id": row.id,
        "labeler_id": row.labeler_id,
        "created_at": row.created_at,
        "superseded_at": row.superseded_at,
        "seconds_spent": row.seconds_spent,
    }


def mcq_public(row: McqLabel, rubric_version: int) -> s.McqLabelPublic:
    payload = s.McqPayload(
        rubric_id=row.rubric_id,
        rubric_version=rubric_version,
        answers=row.answers,
        score=row.score,
    )
    return s.McqLabelPublic(**_base(row), episode_id=row.episode_id, payload=payload)


def quality_public(row: QualityLabel) -> s.QualityLabelPublic:
    payload = s.QualityPayload.model_validate({"quality": row.quality})
    return s.QualityLabelPublic(**_base(row), episode_id=row.episode_id, payload=payload)


def thumbs_public(row: ThumbsLabel) -> s.ThumbsLabelPublic:
    payload = s.ThumbsPayload.model_validate({"events": row.events})
    return s.ThumbsLabelPublic(**_base(row), episode_id=row.episode_id, payload=payload)


def markers_public(row: MarkerLabel) -> s.MarkersLabelPublic:
    payload = s.MarkersPayload.model_validate({"markers": row.markers})
    return s.MarkersLabelPublic(**_base(row), episode_id=row.episode_id, payload=payload)


def comparison_public(row: ComparisonLabel, task: str) -> s.ComparisonLabelPublic:
    return s.ComparisonLabelPublic(
        **_base(row),
        task=task,
        left_episode_id=row.left_episode_id,
        right_episode_id=row.right_episode_id,
        payload=s.ComparisonPayload.model_validate({"winner": row.winner}),
    )


def _episode_rows(db: Session, kind: LabelKind, episode_id: str, history: bool) -> list[Any]:
    model = EPISODE_LABEL_MODELS[kind]
    query = select(model).where(model.episode_id == episode_id)
    if not history:
        query = query.where(model.superseded_at.is_(None))
    return list(db.scalars(query.order_by(model.created_at, model.id)))


def _rubric_versions(db: Session, rows: Sequence[McqLabel]) -> dict[int, int]:
    ids = {r.rubric_id for r in rows}
    if not ids:
        return {}
    query = select(Rubric.id, Rubric.version).where(Rubric.id.in_(ids))
    return {rubric_id: version for rubric_id, version in db.execute(query)}


def _visible(rows: list[Any], reader: Reader, key: Any) -> tuple[list[Any], int]:
    """The rows ``reader`` may see, and how many others' rows are held back."""
    if reader.sees_all:
        return rows, 0
    labeled = {key(r) for r in rows if r.labeler_id == reader.user_id and r.superseded_at is None}
    shown = [r for r in rows if key(r) in labeled]
    return shown, len(rows) - len(shown)


def episode_labels(
    db: Session, episode_id: str, reader: Reader, *, history: bool = False
) -> s.EpisodeLabelsPublic:
    """The labels of one episode ``reader`` may see (all versions when ``history``)."""
    hidden: dict[str, int] = {}
    shown: dict[LabelKind, list[Any]] = {}
    for kind in EPISODE_LABEL_MODELS:
        rows, hidden[kind.value] = _visible(
            _episode_rows(db, kind, episode_id, history), reader, lambda r: r.episode_id
        )
        shown[kind] = rows
    query = (
        select(ComparisonLabel, Task.name)
        .join(Task, Task.id == ComparisonLabel.task_id)
        .where(
            or_(
                ComparisonLabel.left_episode_id == episode_id,
                ComparisonLabel.right_episode_id == episode_id,
            )
        )
    )
    if not history:
        query = query.where(ComparisonLabel.superseded_at.is_(None))
    pairs = db.execute(query.order_by(ComparisonLabel.created_at, ComparisonLabel.id)).all()
    names = {row.id: name for row, name in pairs}
    comparisons, hidden["comparison"] = _visible(
        [row for row, _ in pairs], reader, lambda r: r.pair_key
    )
    versions = _rubric_versions(db, shown[LabelKind.mcq])
    return s.EpisodeLabelsPublic(
        episode_id=episode_id,
        mcq=[mcq_public(r, versions[r.rubric_id]) for r in shown[LabelKind.mcq]],
        quality=[quality_public(r) for r in shown[LabelKind.quality]],
        thumbs=[thumbs_public(r) for r in shown[LabelKind.thumbs]],
        markers=[markers_public(r) for r in shown[LabelKind.markers]],
        comparisons=[comparison_public(r, names[r.id]) for r in comparisons],
        hidden=hidden,
    )


@dataclass(frozen=True)
class LabelFilter:
    task_id: int | None = None
    labeler_id: int | None = None
    episode_id: str | None = None
    history: bool = False


def _filtered(query: Select[Any], model: type[AnyLabel], f: LabelFilter) -> Select[Any]:
    if f.labeler_id is not None:
        query = query.where(model.labeler_id == f.labeler_id)
    if not f.history:
        query = query.where(model.superseded_at.is_(None))
    if model is ComparisonLabel:
        if f.task_id is not None:
            query = query.where(ComparisonLabel.task_id == f.task_id)
        if f.episode_id is not None:
            query = query.where(
                or_(
                    ComparisonLabel.left_episode_id == f.episode_id,
                    ComparisonLabel.right_episode_id == f.episode_id,
                )
            )
        return query
    episode_model = cast(type[McqLabel | QualityLabel | ThumbsLabel | MarkerLabel], model)
    if f.task_id is not None:
        query = query.where(
            episode_model.episode_id.in_(select(Episode.id).where(Episode.task_id == f.task_id))
        )
    if f.episode_id is not None:
        query = query.where(episode_model.episode_id == f.episode_id)
    return query


def list_labels(
    db: Session,
    kind: LabelKind,
    f: LabelFilter,
    *,
    limit: int,
    offset: int,
    newest_first: bool = False,
) -> tuple[list[s.AnyLabelPublic], int]:
    """Labels of one kind, oldest (or newest) first, filtered; for QC, export and a
    labeler's recent work."""
    model: type[AnyLabel] = (
        ComparisonLabel if kind is LabelKind.comparison else EPISODE_LABEL_MODELS[kind]
    )
    query = _filtered(select(model), model, f)
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    order = (
        (model.created_at.desc(), model.id.desc()) if newest_first else (model.created_at, model.id)
    )
    rows = list(db.scalars(query.order_by(*order).limit(limit).offset(offset)))
    items: list[s.AnyLabelPublic]
    if kind is LabelKind.comparison:
        names = {i: name for i, name in db.execute(select(Task.id, Task.name))}
        items = [comparison_public(r, names[r.task_id]) for r in rows]  # type: ignore[union-attr]
    elif kind is LabelKind.mcq:
        versions = _rubric_versions(db, rows)  # type: ignore[arg-type]
        items = [mcq_public(r, versions[r.rubric_id]) for r in rows]  # type: ignore[union-attr]
    else:
        convert = {
            LabelKind.quality: quality_public,
            LabelKind.thumbs: thumbs_public,
            LabelKind.markers: markers_public,
        }[kind]
        items = [convert(r) for r in rows]  # type: ignore[operator]
    return items, total
