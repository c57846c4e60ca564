"""Per-labeler quality control: counts, pace, agreement with gold and with each other.

Loads the labels in scope (one task, or all) as plain payloads and hands them to the pure
functions of ``backend.labeling.agreement``. Current labels count for agreement; every
submission, replaced ones included, counts for pace (it was work).
"""

from __future__ import annotations

import datetime as dt
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.auth.models import Role, User
from backend.episodes.models import Episode
from backend.fleet.models import Task
from backend.labeling import agreement
from backend.labeling import schemas as s
from backend.labeling.models import (
    ComparisonLabel,
    GoldLabel,
    LabelKind,
    MarkerLabel,
    McqLabel,
    QualityLabel,
    ThumbsLabel,
)

# Each episode kind's table and its payload column, named as the payload's key.
PAYLOAD_COLUMNS: dict[LabelKind, tuple[type[Any], str]] = {
    LabelKind.mcq: (McqLabel, "answers"),
    LabelKind.quality: (QualityLabel, "quality"),
    LabelKind.thumbs: (ThumbsLabel, "events"),
    LabelKind.markers: (MarkerLabel, "markers"),
}


@dataclass
class Submissions:
    """Every submission of one labeler: times [Unix s] and reported seconds spent."""

    times_s: list[float] = field(default_factory=list)
    seconds_spent: list[float | None] = field(default_factory=list)
    first: dt.datetime | None = None
    last: dt.datetime | None = None

    def add(self, at: dt.datetime, seconds_spent: float | None) -> None:
        self.times_s.append(at.timestamp())
        self.seconds_spent.append(seconds_spent)
        self.first = at if self.first is None else min(self.first, at)
        self.last = at if self.last is None else max(self.last, at)


@dataclass
class Loaded:
    current: dict[LabelKind, list[agreement.Rated]] = field(
        default_factory=lambda: defaultdict(list)
    )
    submissions: dict[int, Submissions] = field(default_factory=lambda: defaultdict(Submissions))


@dataclass(frozen=True)
class Submitted:
    """One label submission, replaced ones included: what the stats of labelers read.

    ``item`` is the episode id (episode kinds) or the pair key (comparisons); ``payload``
    is the kind's payload under its key (comparisons: ``{"choice": left|right|tie}``, named
    by episode so (a, b) → left and (b, a) → right agree); ``current`` is False once
    replaced by a newer label.
    """

    kind: LabelKind
    item: str
    labeler_id: int
    payload: dict[str, Any]
    at: dt.datetime
    current: bool
    seconds_spent: float | None


def submitted_labels(db: Session, task_id: int | None) -> Iterator[Submitted]:
    """Every label submission of one task (or all tasks), every kind."""
    for kind, (model, key) in PAYLOAD_COLUMNS.items():
        query = select(
            model.episode_id,
            model.labeler_id,
            getattr(model, key),
            model.created_at,
            model.superseded_at,
            model.seconds_spent,
        )
        if task_id is not None:
            query = query.join(Episode, Episode.id == model.episode_id).where(
                Episode.task_id == task_id
            )
        for episode_id, who, value, at, superseded, spent in db.execute(query):
            yield Submitted(kind, episode_id, who, {key: value}, at, superseded is None, spent)
    pairs = select(
        ComparisonLabel.pair_key,
        ComparisonLabel.labeler_id,
        ComparisonLabel.left_episode_id,
        ComparisonLabel.right_episode_id,
        ComparisonLabel.winner,
        ComparisonLabel.created_at,
        ComparisonLabel.superseded_at,
        ComparisonLabel.seconds_spent,
    )
    if task_id is not None:
        pairs = pairs.where(ComparisonLabel.task_id == task_id)
    for key, who, left, right, winner, at, superseded, spent in db.execute(pairs):
        choice = {"left": left, "right": right}.get(winner, "tie")
        yield Submitted(
            LabelKind.comparison, key, who, {"choice": choice}, at, superseded is None, spent
        )


def current_gold(db: Session, task_id: int | None) -> dict[tuple[str, str], dict[str, Any]]:
    """The current gold answers of one task (or all): (episode id, kind) → expected."""
    query = select(GoldLabel.episode_id, GoldLabel.kind, GoldLabel.expected).where(
        GoldLabel.superseded_at.is_(None)
    )
    if task_id is not None:
        query = query.join(Episode, Episode.id == GoldLabel.episode_id).where(
            Episode.task_id == task_id
        )
    return {(episode_id, kind): expected for episode_id, kind, expected in db.execute(query)}


def _load(db: Session, task_id: int | None) -> Loaded:
    loaded = Loaded()
    for label in submitted_labels(db, task_id):
        loaded.submissions[label.labeler_id].add(label.at, label.seconds_spent)
        if label.current:
            loaded.current[label.kind].append((label.item, label.labeler_id, label.payload))
    return loaded


def _row(
    user_id: int,
    username: str,
    loaded: Loaded,
    gold: dict[tuple[str, str], dict[str, Any]],
    peer: dict[LabelKind, dict[int, float]],
) -> s.LabelerStats:
    counts, gold_items = s.KindCounts(), s.KindCounts()
    gold_agreement, peers = s.KindValues(), s.KindValues()
    for kind in LabelKind:
        rated = loaded.current.get(kind, [])
        mine = [(item, payload) for item, who, payload in rated if who == user_id]
        setattr(counts, kind.value, len(mine))
        setattr(peers, kind.value, peer[kind].get(user_id))
        if kind is LabelKind.comparison:
            continue  # no gold for comparisons
        against = [(p, gold[(item, kind.value)]) for item, p in mine if (item, kind.value) in gold]
        setattr(gold_items, kind.value, len(against))
        setattr(gold_agreement, kind.value, agreement.mean_agreement(kind.value, against))
    work = loaded.submissions.get(user_id, Submissions())
    return s.LabelerStats(
        labeler_id=user_id,
        username=username,
        labels=counts,
        submissions=len(work.times_s),
        labels_per_hour=agreement.labels_per_hour(work.times_s),
        median_seconds_per_label=agreement.median_seconds(work.seconds_spent),
        gold_agreement=gold_agreement,
        gold_items=gold_items,
        peer_agreement=peers,
        first_label_at=work.first,
        last_label_at=work.last,
    )


def labeler_stats(db: Session, task: Task | None, only: int | None) -> s.LabelerStatsPublic:
    """Stats of every labeler (users with the labeler role, and anyone who labeled), or of
    user ``only``; α and its units are over all labelers either way."""
    loaded = _load(db, task.id if task else None)
    gold = current_gold(db, task.id if task else None)
    users = {
        user.id: user
        for user in db.scalars(select(User).order_by(User.id))
        if user.id in loaded.submissions or Role.labeler.value in user.roles
    }
    if only is not None:
        users = {uid: u for uid, u in users.items() if uid == only}
        if only not in users and (user := db.get(User, only)) is not None:
            users[only] = user
    alpha, units = s.KindValues(), s.KindCounts()
    peer = {
        kind: agreement.peer_agreements(kind.value, loaded.current.get(kind, []))
        for kind in LabelKind
    }
    for kind in LabelKind:
        found = agreement.reliability_units(kind.value, loaded.current.get(kind, []))
        setattr(units, kind.value, sum(1 for u in found.values() if len(u) >= 2))
        setattr(alpha, kind.value, agreement.alpha(found, agreement.ALPHA_LEVELS[kind.value]))
    return s.LabelerStatsPublic(
        task=task.name if task else None,
        labelers=[_row(uid, u.username, loaded, gold, peer) for uid, u in users.items()],
        alpha=alpha,
        alpha_units=units,
    )
