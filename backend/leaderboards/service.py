"""Leaderboards: loads what the metrics need and assembles the rows.

Tutors' rows are per (tutor, task) over their teleoperated episodes that ended (finished,
recovered or failed; deleted ones left out); labelers' rows over their current labels and
every submission. The metrics themselves are ``backend.leaderboards.metrics``. Medians are
over every row of a task, so a caller who sees only their own row still sees how it
compares.
"""

from __future__ import annotations

import datetime as dt
import statistics
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.auth.models import Role, User
from backend.episodes.models import Episode, EpisodeMode, EpisodeStatus
from backend.episodes.service import duration_s
from backend.fleet.models import Task
from backend.labeling import agreement
from backend.labeling.models import LabelKind, ThumbsLabel
from backend.labeling.schemas import KindValues
from backend.labeling.stats import current_gold, submitted_labels
from backend.leaderboards import metrics as m
from backend.leaderboards import schemas as s
from backend.leaderboards.moments import MomentStore
from backend.leaderboards.rewards import episode_rewards
from backend.queue.models import TeleopSession

ENDED = (EpisodeStatus.finished, EpisodeStatus.recovered, EpisodeStatus.failed)
SUCCESS_COUNTED = "the simulator's success check; the tutor's outcome where it has none"
DAY_S = 86400.0


def _rule(window_days: int, thresholds: dict[str, float]) -> s.DriftRule:
    return s.DriftRule(
        window_days=window_days, min_items=m.MIN_DRIFT_ITEMS, z=m.DRIFT_Z, thresholds=thresholds
    )


def _drift(d: m.Drift) -> s.DriftPublic:
    return s.DriftPublic(
        recent=d.recent,
        history=d.history,
        recent_n=d.recent_n,
        history_n=d.history_n,
        delta=d.delta,
        flagged=d.flagged,
        direction=d.direction,
    )


def _median_of(values: Iterable[float | None]) -> float | None:
    return m.median(v for v in values if v is not None)


def _utc(t_s: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(t_s, dt.UTC)


# --- tutors ----------------------------------------------------------------------------------


@dataclass
class _TutorEpisodes:
    facts: list[m.EpisodeFacts]
    stale: int = 0
    # Recorded outside any teleop session (bot demonstrations, imports): their own
    # length is their time at a robot.
    sessionless_s: float = 0.0


def _ended_episodes(db: Session, task: Task | None) -> list[Episode]:
    query = select(Episode).where(
        Episode.tutor_id.is_not(None),
        Episode.mode == EpisodeMode.teleop,
        Episode.status.in_(ENDED),
        Episode.deleted_at.is_(None),
        Episode.ended_at.is_not(None),
    )
    if task is not None:
        query = query.where(Episode.task_id == task.id)
    return list(db.scalars(query.order_by(Episode.started_at, Episode.id)))


def _thumbs_down(db: Session, task: Task | None) -> dict[str, float]:
    """Per episode, its thumbs-downs averaged over the labelers who gave it thumbs."""
    query = (
        select(ThumbsLabel.episode_id, ThumbsLabel.events)
        .join(Episode, Episode.id == ThumbsLabel.episode_id)
        .where(ThumbsLabel.superseded_at.is_(None), Episode.tutor_id.is_not(None))
    )
    if task is not None:
        query = query.where(Episode.task_id == task.id)
    downs: dict[str, list[int]] = defaultdict(list)
    for episode_id, events in db.execute(query):
        downs[episode_id].append(sum(1 for e in events or () if not e.get("up")))
    return {episode_id: statistics.fmean(n) for episode_id, n in downs.items()}


def _session_seconds(
    db: Session, task: Task | None, now: dt.datetime
) -> tuple[dict[tuple[int, int], float], set[str]]:
    """Per (user, task), the seconds of their teleop sessions (an open one until now); and
    every session's id."""
    query = select(
        TeleopSession.id,
        TeleopSession.user_id,
        TeleopSession.task_id,
        TeleopSession.started_at,
        TeleopSession.ended_at,
    )
    if task is not None:
        query = query.where(TeleopSession.task_id == task.id)
    held: dict[tuple[int, int], float] = defaultdict(float)
    ids: set[str] = set()
    for session_id, user_id, task_id, started, ended in db.execute(query):
        held[(user_id, task_id)] += max(0.0, ((ended or now) - started).total_seconds())
        ids.add(session_id)
    return held, ids


def _fumbles(episode: Episode, counted: dict[str, Any]) -> int | None:
    # A summary that carries the count (a shard that counts them) wins over the file.
    value = (episode.summary or {}).get("fumbles")
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return value
    found = counted.get(episode.id)
    return None if found is None else int(found.fumbles)


def _facts(
    episode: Episode,
    rewards: dict[str, tuple[float | None, bool]],
    downs: dict[str, float],
    counted: dict[str, Any],
) -> m.EpisodeFacts:
    detected = (episode.summary or {}).get("success_detected")
    reward, _ = rewards.get(episode.id, (None, False))
    return m.EpisodeFacts(
        started_s=episode.started_at.timestamp(),
        duration_s=duration_s(episode) or 0.0,
        success_detected=detected if isinstance(detected, bool) else None,
        outcome=episode.outcome,
        reward=reward,
        fumbles=_fumbles(episode, counted),
        thumbs_down=downs.get(episode.id),
    )


def _tutor_row(
    tutor: User,
    task: str,
    held: _TutorEpisodes,
    teleop_s: float,
    now_s: float,
    window_s: float,
) -> s.TutorRow:
    facts = held.facts
    since = now_s - window_s
    recent, history = m.split_by_time(facts, (f.started_s for f in facts), since)
    rewarded = [f for f in facts if f.reward is not None]
    reward_recent, reward_history = m.split_by_time(
        [f.reward for f in rewarded if f.reward is not None], (f.started_s for f in rewarded), since
    )
    return s.TutorRow(
        tutor_id=tutor.id,
        username=tutor.username,
        task=task,
        episodes=len(facts),
        episodes_recent=len(recent),
        mean_reward=m.mean_reward(facts),
        rewarded_episodes=len(rewarded),
        stale_rewards=held.stale,
        success_rate=m.success_rate(facts),
        tutor_success_rate=m.tutor_success_rate(facts),
        median_success_s=m.median_success_s(facts),
        teleop_hours=teleop_s / 3600.0,
        episodes_per_hour=m.episodes_per_hour(len(facts), teleop_s),
        fumbles_per_episode=m.fumbles_per_episode(facts),
        fumble_episodes=sum(1 for f in facts if f.fumbles is not None),
        thumbs_down_per_min=m.thumbs_down_per_min(facts),
        thumbs_episodes=sum(1 for f in facts if f.thumbs_down is not None),
        drift=s.TutorDrift(
            mean_reward=_drift(m.drift(reward_recent, reward_history, m.REWARD_DRIFT)),
            success_rate=_drift(
                m.drift(
                    [float(m.succeeded(f)) for f in recent],
                    [float(m.succeeded(f)) for f in history],
                    m.SUCCESS_DRIFT,
                )
            ),
        ),
        trend=[
            s.TrendPoint(
                start=_utc(b.start_s),
                episodes=b.episodes,
                success_rate=b.success_rate,
                mean_reward=b.mean_reward,
            )
            for b in m.trend(facts, now_s, window_s)
        ],
    )


def _tutor_medians(task: str, rows: Sequence[s.TutorRow]) -> s.TutorMedians:
    def of(value: Callable[[s.TutorRow], float | None]) -> float | None:
        return _median_of(value(r) for r in rows)

    return s.TutorMedians(
        task=task,
        tutors=len(rows),
        episodes=sum(r.episodes for r in rows),
        mean_reward=of(lambda r: r.mean_reward),
        success_rate=of(lambda r: r.success_rate),
        median_success_s=of(lambda r: r.median_success_s),
        episodes_per_hour=of(lambda r: r.episodes_per_hour),
        fumbles_per_episode=of(lambda r: r.fumbles_per_episode),
        thumbs_down_per_min=of(lambda r: r.thumbs_down_per_min),
    )


def _best_first(value: float | None) -> tuple[bool, float]:
    return (value is None, -(value or 0.0))


def tutor_leaderboard(
    db: Session,
    moments: MomentStore,
    task: Task | None,
    window_days: int,
    *,
    only: int | None,
    now: dt.datetime,
) -> s.TutorLeaderboardPublic:
    """Every tutor's row per task (``task``: that task only); ``only``: that user's rows,
    the medians still over every tutor."""
    episodes = _ended_episodes(db, task)
    rewards = episode_rewards(db, task)
    downs = _thumbs_down(db, task)
    counted: dict[str, Any] = dict(moments.counts(episodes))
    sessions, session_ids = _session_seconds(db, task, now)
    by_row: dict[tuple[int, int], _TutorEpisodes] = defaultdict(lambda: _TutorEpisodes([]))
    for episode in episodes:
        assert episode.tutor_id is not None  # selected so
        held = by_row[(episode.tutor_id, episode.task_id)]
        held.facts.append(_facts(episode, rewards, downs, counted))
        held.stale += int(rewards.get(episode.id, (None, False))[1])
        if episode.session_id not in session_ids:
            held.sessionless_s += duration_s(episode) or 0.0
    tasks = {t.id: t.name for t in db.scalars(select(Task))}
    tutor_ids = {tutor_id for tutor_id, _ in by_row}
    users = {u.id: u for u in db.scalars(select(User).where(User.id.in_(tutor_ids)))}
    now_s, window_s = now.timestamp(), window_days * DAY_S
    rows = [
        _tutor_row(
            users[tutor_id],
            tasks[task_id],
            held,
            sessions.get((tutor_id, task_id), 0.0) + held.sessionless_s,
            now_s,
            window_s,
        )
        for (tutor_id, task_id), held in by_row.items()
        if tutor_id in users
    ]
    rows.sort(key=lambda r: (*_best_first(r.mean_reward), *_best_first(r.success_rate), r.username))
    per_task: dict[str, list[s.TutorRow]] = defaultdict(list)
    for row in rows:
        per_task[row.task].append(row)
    return s.TutorLeaderboardPublic(
        task=task.name if task else None,
        window_days=window_days,
        generated_at=now,
        own_rows_only=only is not None,
        success_counted=SUCCESS_COUNTED,
        drift_rule=_rule(
            window_days, {"mean_reward": m.REWARD_DRIFT, "success_rate": m.SUCCESS_DRIFT}
        ),
        rows=[r for r in rows if only is None or r.tutor_id == only],
        medians=[_tutor_medians(name, per_task[name]) for name in sorted(per_task)],
    )


# --- labelers --------------------------------------------------------------------------------


@dataclass
class _Labels:
    current: list[m.RatedLabel]
    # Every submission, replaced ones included: (labeler, time [Unix s], seconds spent).
    submissions: list[tuple[int, float, float | None]]


def _labels(db: Session, task: Task | None) -> _Labels:
    loaded = _Labels([], [])
    for label in submitted_labels(db, None if task is None else task.id):
        at_s = label.at.timestamp()
        loaded.submissions.append((label.labeler_id, at_s, label.seconds_spent))
        if label.current:
            loaded.current.append(
                m.RatedLabel(label.kind.value, label.item, label.labeler_id, label.payload, at_s)
            )
    return loaded


def _alpha(current: Sequence[m.RatedLabel]) -> KindValues:
    alpha = KindValues()
    for kind in LabelKind:
        rated = [(lb.item, lb.labeler, lb.payload) for lb in current if lb.kind == kind.value]
        units = agreement.reliability_units(kind.value, rated)
        setattr(alpha, kind.value, agreement.alpha(units, agreement.ALPHA_LEVELS[kind.value]))
    return alpha


def _agreement_drift(scored: Sequence[m.Scored], since_s: float) -> m.Drift:
    recent, history = m.split_by_time([x.score for x in scored], (x.at_s for x in scored), since_s)
    return m.drift(recent, history, m.AGREEMENT_DRIFT)


def _labeler_row(
    user: User,
    current: Sequence[m.RatedLabel],
    submitted: Sequence[tuple[float, float | None]],
    gold: Sequence[m.Scored],
    peer: Sequence[m.Scored],
    since_s: float,
) -> s.LabelerRow:
    times = [t for t, _ in submitted]
    recent_times, history_times = m.split_by_time(times, times, since_s)
    return s.LabelerRow(
        labeler_id=user.id,
        username=user.username,
        labels=len(current),
        labels_recent=sum(1 for lb in current if lb.at_s >= since_s),
        submissions=len(submitted),
        labels_per_hour=agreement.labels_per_hour(times),
        median_seconds_per_label=agreement.median_seconds(spent for _, spent in submitted),
        gold_agreement=m.mean(x.score for x in gold),
        gold_items=len(gold),
        peer_agreement=m.mean(x.score for x in peer),
        peer_items=len(peer),
        drift=s.LabelerDrift(
            gold_agreement=_drift(_agreement_drift(gold, since_s)),
            peer_agreement=_drift(_agreement_drift(peer, since_s)),
            labels_per_hour=_drift(
                m.rate_drift(
                    agreement.labels_per_hour(recent_times),
                    agreement.labels_per_hour(history_times),
                    len(recent_times),
                    len(history_times),
                )
            ),
        ),
    )


def labeler_leaderboard(
    db: Session, task: Task | None, window_days: int, *, only: int | None, now: dt.datetime
) -> s.LabelerLeaderboardPublic:
    """Every labeler's row (users with the labeler role, and anyone who labeled); ``only``:
    that user's row, the medians and α still over every labeler."""
    loaded = _labels(db, task)
    gold = m.gold_scores(loaded.current, current_gold(db, None if task is None else task.id))
    peer = m.peer_scores(loaded.current)
    current: dict[int, list[m.RatedLabel]] = defaultdict(list)
    for label in loaded.current:
        current[label.labeler].append(label)
    submitted: dict[int, list[tuple[float, float | None]]] = defaultdict(list)
    for who, at_s, spent in loaded.submissions:
        submitted[who].append((at_s, spent))
    users = [
        u
        for u in db.scalars(select(User).order_by(User.id))
        if u.id in submitted or Role.labeler.value in u.roles
    ]
    since_s = now.timestamp() - window_days * DAY_S
    rows = [
        _labeler_row(
            u, current[u.id], submitted[u.id], gold.get(u.id, []), peer.get(u.id, []), since_s
        )
        for u in users
    ]
    rows.sort(
        key=lambda r: (*_best_first(r.gold_agreement), *_best_first(r.peer_agreement), r.username)
    )
    return s.LabelerLeaderboardPublic(
        task=task.name if task else None,
        window_days=window_days,
        generated_at=now,
        own_rows_only=only is not None,
        drift_rule=_rule(
            window_days,
            {
                "gold_agreement": m.AGREEMENT_DRIFT,
                "peer_agreement": m.AGREEMENT_DRIFT,
                "labels_per_hour": m.RATE_DRIFT,
            },
        ),
        rows=[r for r in rows if only is None or r.labeler_id == only],
        medians=s.LabelerMedians(
            labelers=len(rows),
            labels_per_hour=_median_of(r.labels_per_hour for r in rows),
            gold_agreement=_median_of(r.gold_agreement for r in rows),
            peer_agreement=_median_of(r.peer_agreement for r in rows),
        ),
        alpha=_alpha(loaded.current),
    )
