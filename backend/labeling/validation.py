"""The checks a label body needs the database for: the episode, its task and duration, the
rubric version. Each failure is a 422 naming the field (``backend.labeling.errors``).

Label bodies and gold labels share them: ``prefix`` is where the payload sits in the body
(``body`` for a label, ``body.expected`` for gold).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.episodes.models import Episode, EpisodeStatus
from backend.fleet.models import Task
from backend.labeling.errors import invalid_field
from backend.labeling.models import Rubric
from backend.labeling.schemas import MarkersAnswer, McqAnswers, ThumbsAnswer
from backend.labeling.scoring import answer_problems, mcq_score
from kit.errors import NotFound

# A failed demonstration is still worth judging; recording, discarded and deleted are not.
LABELABLE = (EpisodeStatus.finished, EpisodeStatus.recovered, EpisodeStatus.failed)
# Times up to this far past the recorded end are the end (the player's last frame, rounding).
END_TOLERANCE_S = 1e-3


@dataclass(frozen=True)
class LabelItem:
    """An episode that may be labeled, with its task and recorded length [s] (None: unknown)."""

    episode: Episode
    task: Task
    duration_s: float | None


def episode_duration_s(episode: Episode) -> float | None:
    """The recorded length [s]: the longer of the file's frame span and the wall-clock span."""
    spans = []
    if episode.ended_at is not None:
        spans.append((episode.ended_at - episode.started_at).total_seconds())
    # Older episodes may not report it (or as text); the wall-clock span stands then.
    with contextlib.suppress(TypeError, ValueError):
        spans.append(float(episode.summary.get("duration_s")))  # type: ignore[arg-type]
    return max(spans) if spans else None


def labelable_episode(db: Session, episode_id: str, field: str = "path.episode_id") -> LabelItem:
    """The episode to label, with its task.

    Raises:
        NotFound: no such (live) episode, when ``field`` is the path.
        InvalidInput: no such episode named in the body, or one that is not labelable.
    """
    row = db.execute(
        select(Episode, Task)
        .join(Task, Task.id == Episode.task_id)
        .where(Episode.id == episode_id, Episode.deleted_at.is_(None))
    ).first()
    if row is None:
        if field.startswith("path"):
            raise NotFound(f"no episode with id {episode_id!r}")
        raise invalid_field(field, f"no episode with id {episode_id!r}")
    episode, task = row
    if episode.status not in LABELABLE:
        raise invalid_field(
            field,
            f"episode {episode_id} is {episode.status}; only finished, recovered or failed "
            "episodes are labeled",
            expected=[s.value for s in LABELABLE],
        )
    return LabelItem(episode, task, episode_duration_s(episode))


def rubric_answers(
    db: Session, task: Task, body: McqAnswers, prefix: str = "body"
) -> tuple[Rubric, dict[str, bool], float]:
    """The rubric version answered, the answers and their score in [0, 10].

    Raises:
        InvalidInput: a rubric of another task or none; an unknown or unanswered key.
    """
    rubric = db.get(Rubric, body.rubric_id)
    if rubric is None or rubric.task_id != task.id:
        current = db.scalar(
            select(Rubric.id).where(Rubric.task_id == task.id).order_by(Rubric.version.desc())
        )
        raise invalid_field(
            f"{prefix}.rubric_id",
            f"no rubric {body.rubric_id} for task {task.name!r}",
            expected=f"a rubric id of {task.name} (current: {current})",
        )
    keys = [str(q["key"]) for q in rubric.questions]
    missing, unknown = answer_problems(keys, body.answers)
    if unknown:
        raise invalid_field(
            f"{prefix}.answers.{unknown[0]}",
            f"{unknown[0]!r} is not a question of rubric {rubric.id} (version {rubric.version})",
            expected=keys,
        )
    if missing:
        raise invalid_field(
            f"{prefix}.answers",
            f"every question must be answered; missing: {', '.join(missing)}",
            expected=keys,
        )
    answers = {key: body.answers[key] for key in keys}
    return rubric, answers, mcq_score(rubric.questions, answers)


def _check_time(field: str, t_s: float, duration_s: float | None) -> None:
    if duration_s is not None and t_s > duration_s + END_TOLERANCE_S:
        raise invalid_field(
            field,
            f"{t_s} s is past the episode's end ({duration_s:.3f} s)",
            expected=f"0 <= t_s <= {duration_s:.3f}",
        )


def thumbs_events(
    body: ThumbsAnswer, duration_s: float | None, prefix: str = "body"
) -> list[dict[str, Any]]:
    """The events in time order.

    Raises:
        InvalidInput: an event past the episode's end.
    """
    for i, event in enumerate(body.events):
        _check_time(f"{prefix}.events.{i}.t_s", event.t_s, duration_s)
    events = [e.model_dump() for e in body.events]
    return sorted(events, key=lambda e: float(e["t_s"]))


def marker_set(
    task: Task, body: MarkersAnswer, duration_s: float | None, prefix: str = "body"
) -> list[dict[str, Any]]:
    """The corrected markers by subtask index, each with its subtask's name.

    Raises:
        InvalidInput: an index the task has no subtask for, a name that is not that
            subtask's, a time past the episode's end.
    """
    names = list(task.subtasks)
    markers = []
    for i, marker in enumerate(body.markers):
        field = f"{prefix}.markers.{i}"
        if marker.index >= len(names):
            raise invalid_field(
                f"{field}.index",
                f"task {task.name!r} has no subtask {marker.index}",
                expected={str(k): name for k, name in enumerate(names)},
            )
        name = names[marker.index]
        if marker.name is not None and marker.name != name:
            raise invalid_field(
                f"{field}.name",
                f"subtask {marker.index} of {task.name!r} is {name!r}, not {marker.name!r}",
                expected=name,
            )
        _check_time(f"{field}.t_s", marker.t_s, duration_s)
        markers.append({"index": marker.index, "name": name, "t_s": marker.t_s})
    return sorted(markers, key=lambda m: int(m["index"]))
