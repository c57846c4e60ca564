"""The labeling queue: what is left to label per task and kind, and what a labeler does next.

Labelable episodes are the finished, recovered and failed ones (not recording, discarded or
deleted) with at least one recorded frame: a shard that died before its first frame leaves a
recovered episode whose replay has nothing to show (409), so it is never offered. An
episode is in the backlog of a kind while its current labels of that kind (for comparisons:
the current comparisons it takes part in) are below the task's target. A labeler is never
given their own teleop episode, nor one they already labeled with that kind, nor a pair
they already judged.

Episode kinds go oldest first (by start time), skipping episodes other labelers were just
given (``backend.labeling.offers``) while that leaves anything below target. Comparisons
are chosen among the least-compared episodes by ``backend.rewards.active_pairing`` (the
``pairing`` setting "active", the default: the most informative pair under the current
ratings) or ``backend.labeling.pairing.next_pair`` ("random"). An active pair just offered
to another labeler is passed over for the next best, so labelers asking at once get
different pairs.
"""

from __future__ import annotations

import datetime as dt
import random
from collections import Counter
from collections.abc import Callable
from typing import Any

import redis
from sqlalchemy import ColumnElement, Select, and_, case, func, or_, select, union_all
from sqlalchemy.orm import Session

from backend.episodes.models import Episode
from backend.fleet.models import Task
from backend.labeling import offers
from backend.labeling import schemas as s
from backend.labeling.errors import NothingToLabel
from backend.labeling.models import (
    DEFAULT_TARGETS,
    EPISODE_LABEL_MODELS,
    ComparisonLabel,
    LabelKind,
)
from backend.labeling.pairing import PairCandidate, next_pair, pair_key
from backend.labeling.service import all_targets, targets
from backend.labeling.validation import LABELABLE
from backend.rewards.active_pairing import next_pair_active
from backend.rewards.repository import ratings_of

# Oldest candidates looked at per request when skipping others' offers.
OFFER_LOOKAHEAD = 50
# Least-compared episodes a pair is drawn from.
PAIR_CANDIDATES = 500
# Active pairs tried past those offered to other labelers before one is shared.
ACTIVE_PAIR_TRIES = 4


def _labelable() -> ColumnElement[bool]:
    statuses = [status.value for status in LABELABLE]
    return and_(Episode.status.in_(statuses), Episode.deleted_at.is_(None), Episode.frame_count > 0)


def _not_own(labeler_id: int) -> ColumnElement[bool]:
    return or_(Episode.tutor_id.is_(None), Episode.tutor_id != labeler_id)


def _counts(kind: LabelKind) -> Any:
    """Subquery (episode_id, n): current labels of ``kind`` per episode."""
    if kind is LabelKind.comparison:
        current = ComparisonLabel.superseded_at.is_(None)
        sides = union_all(
            select(ComparisonLabel.left_episode_id.label("episode_id")).where(current),
            select(ComparisonLabel.right_episode_id.label("episode_id")).where(current),
        ).subquery()
        return (
            select(sides.c.episode_id, func.count().label("n"))
            .group_by(sides.c.episode_id)
            .subquery()
        )
    model = EPISODE_LABEL_MODELS[kind]
    return (
        select(model.episode_id.label("episode_id"), func.count().label("n"))
        .where(model.superseded_at.is_(None))
        .group_by(model.episode_id)
        .subquery()
    )


def _labeled_by(kind: LabelKind, labeler_id: int) -> Select[Any]:
    """Episode ids ``labeler_id`` has a current label of an episode ``kind`` on."""
    model = EPISODE_LABEL_MODELS[kind]
    return select(model.episode_id).where(
        model.labeler_id == labeler_id, model.superseded_at.is_(None)
    )


def _my_pairs(db: Session, task_id: int | None, labeler_id: int) -> list[tuple[str, str]]:
    query = select(ComparisonLabel.left_episode_id, ComparisonLabel.right_episode_id).where(
        ComparisonLabel.labeler_id == labeler_id, ComparisonLabel.superseded_at.is_(None)
    )
    if task_id is not None:
        query = query.where(ComparisonLabel.task_id == task_id)
    return [(a, b) for a, b in db.execute(query)]


def _done_by_me(
    db: Session, kind: LabelKind, labeler_id: int, since: dt.datetime | None = None
) -> dict[int, int]:
    """Current labels of ``kind`` by ``labeler_id`` per task id (given at or after ``since``)."""
    if kind is LabelKind.comparison:
        query = (
            select(ComparisonLabel.task_id, func.count())
            .where(
                ComparisonLabel.labeler_id == labeler_id, ComparisonLabel.superseded_at.is_(None)
            )
            .group_by(ComparisonLabel.task_id)
        )
        if since is not None:
            query = query.where(ComparisonLabel.created_at >= since)
    else:
        model = EPISODE_LABEL_MODELS[kind]
        query = (
            select(Episode.task_id, func.count())
            .select_from(model)
            .join(Episode, Episode.id == model.episode_id)
            .where(model.labeler_id == labeler_id, model.superseded_at.is_(None))
            .group_by(Episode.task_id)
        )
        if since is not None:
            query = query.where(model.created_at >= since)
    return {task_id: n for task_id, n in db.execute(query)}


def _pairs_exhausted(
    db: Session,
    task_id: int,
    labeler_id: int,
    pairs: list[tuple[str, str]],
    target: int,
    partners: int,
) -> int:
    """Backlog episodes the labeler has judged against all ``partners - 1`` others they may
    be shown (``partners``: the task's labelable episodes that are not theirs)."""
    ids = {e for pair in pairs for e in pair}
    if not ids:
        return 0
    counts = _counts(LabelKind.comparison)
    rows = db.execute(
        select(Episode.id, func.coalesce(counts.c.n, 0))
        .outerjoin(counts, counts.c.episode_id == Episode.id)
        .where(Episode.id.in_(ids), Episode.task_id == task_id, _labelable(), _not_own(labeler_id))
    )
    seen: dict[str, int] = {episode_id: n for episode_id, n in rows}
    judged = Counter(e for a, b in pairs if a in seen and b in seen for e in (a, b))
    return sum(1 for e, k in judged.items() if seen[e] < target and k >= partners - 1)


def queue(db: Session, labeler_id: int, since: dt.datetime | None = None) -> s.QueuePublic:
    """Per task (by name) and kind: target, labelable episodes, backlog, how many of those
    the caller may be given, and the caller's labels (in all, and since ``since``)."""
    tasks = {i: name for i, name in db.execute(select(Task.id, Task.name).order_by(Task.name))}
    if not tasks:
        return s.QueuePublic(items=[])
    goals = all_targets(db)
    entries: dict[int, list[s.QueueEntry]] = {task_id: [] for task_id in tasks}
    for kind in LabelKind:
        counts = _counts(kind)
        target = case(
            {task_id: goals[task_id][kind] for task_id in tasks},
            value=Episode.task_id,
            else_=DEFAULT_TARGETS[kind],
        )
        below = func.coalesce(counts.c.n, 0) < target
        not_own = _not_own(labeler_id)
        may = [below, not_own]
        if kind is not LabelKind.comparison:
            may.append(Episode.id.not_in(_labeled_by(kind, labeler_id)))
        rows = db.execute(
            select(
                Episode.task_id,
                func.count(),
                func.sum(case((below, 1), else_=0)),
                func.sum(case((and_(*may), 1), else_=0)),
                func.sum(case((not_own, 1), else_=0)),
            )
            .select_from(Episode)
            .outerjoin(counts, counts.c.episode_id == Episode.id)
            .where(_labelable())
            .group_by(Episode.task_id)
        ).all()
        found = {row[0]: tuple(int(v or 0) for v in row[1:]) for row in rows}
        done = _done_by_me(db, kind, labeler_id)
        recent = _done_by_me(db, kind, labeler_id, since) if since is not None else None
        for task_id in tasks:
            total, backlog, available, partners = found.get(task_id, (0, 0, 0, 0))
            if kind is LabelKind.comparison and available:
                pairs = _my_pairs(db, task_id, labeler_id)
                goal = goals[task_id][kind]
                exhausted = _pairs_exhausted(db, task_id, labeler_id, pairs, goal, partners)
                available = available - exhausted if partners >= 2 else 0
            entries[task_id].append(
                s.QueueEntry(
                    task=tasks[task_id],
                    kind=kind.value,
                    target=goals[task_id][kind],
                    episodes=total,
                    backlog=backlog,
                    available=available,
                    done_by_me=done.get(task_id, 0),
                    done_by_me_since=None if recent is None else recent.get(task_id, 0),
                )
            )
    return s.QueuePublic(items=[entry for task_id in tasks for entry in entries[task_id]])


def next_item(
    db: Session,
    client: redis.Redis,
    task: Task,
    kind: LabelKind,
    labeler_id: int,
    rng: random.Random | None = None,
    *,
    pairing: str = "active",
) -> s.NextEpisode | s.NextPair:
    """What ``labeler_id`` should label next in ``task`` with ``kind`` (comparisons paired
    ``pairing``: "active" or "random").

    Raises:
        NothingToLabel: the queue is empty for them.
    """
    target = targets(db, task)[kind]
    if kind is LabelKind.comparison:
        chooser = _active_pair if pairing == "active" else _random_pair
        pair = _next_comparison(
            db, client, task, labeler_id, target, rng or random.Random(), chooser
        )
        return s.NextPair(task=task.name, left_episode_id=pair[0], right_episode_id=pair[1])
    counts = _counts(kind)
    n = func.coalesce(counts.c.n, 0)
    rows = db.execute(
        select(Episode.id, n)
        .outerjoin(counts, counts.c.episode_id == Episode.id)
        .where(
            Episode.task_id == task.id,
            _labelable(),
            _not_own(labeler_id),
            n < target,
            Episode.id.not_in(_labeled_by(kind, labeler_id)),
        )
        .order_by(Episode.started_at, Episode.id)
        .limit(OFFER_LOOKAHEAD)
    ).all()
    if not rows:
        raise _nothing(task, kind)
    others = offers.taken_by_others(client, kind.value, [r[0] for r in rows], labeler_id)
    chosen = next((eid for eid, count in rows if count + others.get(eid, 0) < target), rows[0][0])
    offers.offer(client, kind.value, chosen, labeler_id)
    return s.NextEpisode(kind=kind.value, task=task.name, episode_id=chosen)


PairChooser = Callable[
    [Session, redis.Redis, int, list[PairCandidate], list[frozenset[str]], int, random.Random],
    tuple[str, str] | None,
]


def _random_pair(
    db: Session,
    client: redis.Redis,
    labeler_id: int,
    candidates: list[PairCandidate],
    judged: list[frozenset[str]],
    target: int,
    rng: random.Random,
) -> tuple[str, str] | None:
    return next_pair(candidates, judged, rng, target=target)


def _active_pair(
    db: Session,
    client: redis.Redis,
    labeler_id: int,
    candidates: list[PairCandidate],
    judged: list[frozenset[str]],
    target: int,
    rng: random.Random,
) -> tuple[str, str] | None:
    """The most informative pair not just offered to someone else (the first one found
    when all tried are), offered to ``labeler_id``."""
    ratings = ratings_of(db, [c.episode_id for c in candidates])
    excluded = set(judged)
    first: tuple[str, str] | None = None
    for _ in range(ACTIVE_PAIR_TRIES):
        pair = next_pair_active(candidates, ratings, excluded, rng, target=target)
        if pair is None:
            break
        first = first or pair
        key = pair_key(*pair)
        taken = offers.taken_by_others(client, LabelKind.comparison.value, [key], labeler_id)
        if not taken.get(key):
            first = pair
            break
        excluded.add(frozenset(pair))
    if first is not None:
        offers.offer(client, LabelKind.comparison.value, pair_key(*first), labeler_id)
    return first


def _next_comparison(
    db: Session,
    client: redis.Redis,
    task: Task,
    labeler_id: int,
    target: int,
    rng: random.Random,
    chooser: PairChooser,
) -> tuple[str, str]:
    counts = _counts(LabelKind.comparison)
    n = func.coalesce(counts.c.n, 0)
    rows = db.execute(
        select(Episode.id, n)
        .outerjoin(counts, counts.c.episode_id == Episode.id)
        .where(Episode.task_id == task.id, _labelable(), _not_own(labeler_id))
        .order_by(n, Episode.started_at, Episode.id)
        .limit(PAIR_CANDIDATES)
    ).all()
    candidates = [PairCandidate(episode_id, count) for episode_id, count in rows]
    judged = [frozenset(p) for p in _my_pairs(db, task.id, labeler_id)]
    pair = chooser(db, client, labeler_id, candidates, judged, target, rng)
    if pair is None:
        raise _nothing(task, LabelKind.comparison)
    return pair


def _nothing(task: Task, kind: LabelKind) -> NothingToLabel:
    return NothingToLabel(
        f"nothing left for you to label in {task.name} ({kind.value})",
        detail={"task": task.name, "kind": kind.value},
    )
