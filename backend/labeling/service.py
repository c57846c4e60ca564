"""Rubrics (versioned per task), label targets per task and kind, and gold labels.

A rubric is never edited in place: an admin's change is a new version, so every MCQ label
keeps the questions it answered. The task's current rubric is its highest version; it is
mirrored into ``task.rubric`` so the task catalog shows what labelers answer.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.db import utcnow
from backend.episodes.service import get_episode
from backend.fleet.models import Task
from backend.fleet.service import get_task_by_name
from backend.labeling import schemas as s
from backend.labeling.errors import invalid_field
from backend.labeling.models import DEFAULT_TARGETS, GoldLabel, LabelKind, LabelTarget, Rubric
from backend.labeling.validation import (
    labelable_episode,
    marker_set,
    rubric_answers,
    thumbs_events,
)
from kit.errors import Conflict, NotFound

# --- rubrics -------------------------------------------------------------------------------


def rubric_public(rubric: Rubric, task: str) -> s.RubricPublic:
    return s.RubricPublic(
        id=rubric.id,
        task=task,
        version=rubric.version,
        questions=[s.RubricQuestionPublic.model_validate(q) for q in rubric.questions],
        created_by=rubric.created_by,
        created_at=rubric.created_at,
    )


def current_rubric(db: Session, task: Task) -> Rubric:
    """The task's highest rubric version.

    Raises:
        NotFound: the task has no rubric yet.
    """
    rubric = db.scalar(
        select(Rubric).where(Rubric.task_id == task.id).order_by(Rubric.version.desc()).limit(1)
    )
    if rubric is None:
        raise NotFound(f"task {task.name!r} has no rubric yet; an admin creates one")
    return rubric


def list_rubrics(db: Session, task: Task | None) -> list[s.RubricPublic]:
    """Every rubric version (of one task), by task, newest version first."""
    query = select(Rubric, Task.name).join(Task, Task.id == Rubric.task_id)
    if task is not None:
        query = query.where(Rubric.task_id == task.id)
    rows = db.execute(query.order_by(Task.name, Rubric.version.desc())).all()
    return [rubric_public(rubric, name) for rubric, name in rows]


def get_rubric(db: Session, rubric_id: int) -> s.RubricPublic:
    row = db.execute(
        select(Rubric, Task.name)
        .join(Task, Task.id == Rubric.task_id)
        .where(Rubric.id == rubric_id)
    ).first()
    if row is None:
        raise NotFound(f"no rubric with id {rubric_id}")
    return rubric_public(row[0], row[1])


def create_rubric(
    db: Session, task: Task, questions: Sequence[s.RubricQuestion], created_by: int | None
) -> Rubric:
    """Store ``questions`` as the task's next rubric version (1 for the first).

    Raises:
        InvalidInput: a question about a subtask the task does not have.
        Conflict: another version was stored at the same moment.
    """
    for i, question in enumerate(questions):
        if question.subtask is not None and question.subtask >= len(task.subtasks):
            raise invalid_field(
                f"body.questions.{i}.subtask",
                f"task {task.name!r} has no subtask {question.subtask}",
                expected={str(k): name for k, name in enumerate(task.subtasks)},
            )
    latest = db.scalar(select(func.max(Rubric.version)).where(Rubric.task_id == task.id)) or 0
    stored = [q.model_dump() for q in questions]
    rubric = Rubric(task_id=task.id, version=latest + 1, questions=stored, created_by=created_by)
    db.add(rubric)
    try:
        db.flush()
    except IntegrityError as exc:
        raise Conflict(
            f"another rubric version of {task.name!r} was stored at the same moment; "
            "read the current one and send yours again"
        ) from exc
    task.rubric = stored
    db.flush()
    return rubric


def seed_rubric(db: Session, task: Task, questions: list[dict[str, Any]]) -> Rubric | None:
    """Version 1 from ``questions`` if the task has no rubric yet; seeding again adds
    nothing (admins' later versions are theirs). Returns the new rubric, if any."""
    if db.scalar(select(Rubric.id).where(Rubric.task_id == task.id).limit(1)) is not None:
        return None
    body = s.RubricCreate.model_validate({"questions": questions})
    return create_rubric(db, task, body.questions, created_by=None)


# --- targets -------------------------------------------------------------------------------


def targets(db: Session, task: Task) -> dict[LabelKind, int]:
    """The target per kind for ``task``: what an admin set, else ``DEFAULT_TARGETS``."""
    found = dict(DEFAULT_TARGETS)
    for kind, target in db.execute(
        select(LabelTarget.kind, LabelTarget.target).where(LabelTarget.task_id == task.id)
    ):
        found[LabelKind(kind)] = target
    return found


def all_targets(db: Session) -> dict[int, dict[LabelKind, int]]:
    """Targets of every task: task id → kind → target."""
    found: dict[int, dict[LabelKind, int]] = {}
    for task_id in db.scalars(select(Task.id)):
        found[task_id] = dict(DEFAULT_TARGETS)
    for task_id, kind, target in db.execute(
        select(LabelTarget.task_id, LabelTarget.kind, LabelTarget.target)
    ):
        found.setdefault(task_id, dict(DEFAULT_TARGETS))[LabelKind(kind)] = target
    return found


def targets_public(task: Task, found: dict[LabelKind, int]) -> s.LabelTargetsPublic:
    return s.LabelTargetsPublic(task=task.name, **{k.value: v for k, v in found.items()})


def set_targets(db: Session, task: Task, changes: dict[str, int]) -> dict[LabelKind, int]:
    for kind, target in changes.items():
        row = db.get(LabelTarget, (task.id, kind))
        if row is None:
            db.add(LabelTarget(task_id=task.id, kind=kind, target=target))
        else:
            row.target = target
    db.flush()
    return targets(db, task)


# --- gold ----------------------------------------------------------------------------------


def _expected(db: Session, episode_id: str, body: s.GoldCreate) -> dict[str, Any]:
    """The gold payload, checked as a label of that kind would be, in the label's shape."""
    item = labelable_episode(db, episode_id)
    prefix = "body.expected"
    if isinstance(body, s.McqGold):
        rubric, answers, _ = rubric_answers(db, item.task, body.expected, prefix)
        return {"rubric_id": rubric.id, "answers": answers}
    if isinstance(body, s.ThumbsGold):
        return {"events": thumbs_events(body.expected, item.duration_s, prefix)}
    if isinstance(body, s.MarkersGold):
        return {"markers": marker_set(item.task, body.expected, item.duration_s, prefix)}
    return {"quality": body.expected.quality}


def put_gold(db: Session, episode_id: str, body: s.GoldCreate, created_by: int) -> GoldLabel:
    """Make ``body`` the episode's gold label of its kind; a previous one is superseded.

    Raises:
        NotFound: no such episode. InvalidInput: the expected payload is not a valid label.
        Conflict: another gold label of that kind was stored at the same moment.
    """
    expected = _expected(db, episode_id, body)
    now = utcnow()
    for old in db.scalars(
        select(GoldLabel).where(
            GoldLabel.episode_id == episode_id,
            GoldLabel.kind == body.kind,
            GoldLabel.superseded_at.is_(None),
        )
    ):
        old.superseded_at = now
    gold = GoldLabel(
        episode_id=episode_id,
        kind=body.kind,
        expected=expected,
        created_by=created_by,
        created_at=now,
    )
    try:
        db.flush()
        db.add(gold)
        db.flush()
    except IntegrityError as exc:
        raise Conflict("another gold label of this kind was stored at the same moment") from exc
    return gold


def gold_labels(db: Session, episode_id: str) -> list[GoldLabel]:
    """The episode's current gold labels, by kind.

    Raises:
        NotFound: no such (live) episode.
    """
    get_episode(db, episode_id)
    return list(
        db.scalars(
            select(GoldLabel)
            .where(GoldLabel.episode_id == episode_id, GoldLabel.superseded_at.is_(None))
            .order_by(GoldLabel.kind)
        )
    )


def remove_gold(db: Session, episode_id: str, kind: str) -> None:
    """The episode is no longer gold for ``kind`` (the row is kept, superseded).

    Raises:
        NotFound: no current gold label of that kind.
    """
    row = db.scalar(
        select(GoldLabel).where(
            GoldLabel.episode_id == episode_id,
            GoldLabel.kind == kind,
            GoldLabel.superseded_at.is_(None),
        )
    )
    if row is None:
        raise NotFound(f"episode {episode_id!r} has no gold {kind} label")
    row.superseded_at = utcnow()
    db.flush()


def task_named(db: Session, name: str) -> Task:
    """The task called ``name``.

    Raises:
        NotFound: listing the valid names.
    """
    return get_task_by_name(db, name)
