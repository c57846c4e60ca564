"""The matcher across replicas: its lock belongs to one pass, and a robot to one session."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
import redis
from sqlalchemy import event, select
from sqlalchemy.orm import Session, sessionmaker

from backend.config import Settings
from backend.db import make_engine, make_session_factory, session_scope
from backend.fleet.service import ensure_robot, get_task_by_name
from backend.queue import service
from backend.queue.matcher import LOCK_KEY, Matcher
from backend.queue.models import QueueEntry, SessionStatus, TeleopSession
from sim_fleet import bus
from sim_fleet.pilot import deployments
from sim_fleet.pilot.deployments import Deployment
from tests.factories import make_user


@pytest.fixture()
def session_factory(database_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(database_url)
    yield make_session_factory(engine)
    engine.dispose()


def _robots_online(client: redis.Redis, *robot_ids: str) -> None:
    for rid in robot_ids:
        client.hset(bus.ROBOTS_KEY, rid, bus.encode_registry_entry(0, "idle", None))


def _active_session(db: Session, user_id: int, robot_id: str) -> TeleopSession:
    return TeleopSession(
        id=uuid.uuid4().hex,
        user_id=user_id,
        robot_id=robot_id,
        task_id=get_task_by_name(db, "pick_place").id,
    )


def test_a_pass_that_outlived_its_lock_leaves_the_next_owners_lock_alone(
    redis_client: redis.Redis, session_factory: sessionmaker[Session], settings: Settings
) -> None:
    def slow_pass_factory() -> Session:
        # While this pass runs, its lock expires and another replica takes the lock.
        redis_client.set(LOCK_KEY, b"replica-b", px=2000)
        return session_factory()

    matcher = Matcher(redis_client, slow_pass_factory, settings)  # type: ignore[arg-type]
    assert matcher.run_once() == 0
    assert redis_client.get(LOCK_KEY) == b"replica-b", "the other replica still holds its lock"
    redis_client.delete(LOCK_KEY)
    assert Matcher(redis_client, session_factory, settings).run_once() == 0
    assert redis_client.get(LOCK_KEY) is None, "a pass releases its own lock"


def test_two_overlapping_passes_never_give_one_robot_two_active_sessions(
    redis_client: redis.Redis,
    session_factory: sessionmaker[Session],
    settings: Settings,
    db: Session,
) -> None:
    ensure_robot(db, "s00-r000", 0)
    ensure_robot(db, "s00-r001", 0)
    early, late = make_user(db, "tutor"), make_user(db, "tutor")
    service.join(db, late, [])
    db.commit()
    _robots_online(redis_client, "s00-r000", "s00-r001")

    def overlapped_factory() -> Session:
        session = session_factory()

        @event.listens_for(session, "before_flush", once=True)
        def other_replica_assigns(*_: object) -> None:
            # Between this pass's reads and its writes, another replica (whose pass outlived
            # the lock) gives s00-r000 to another tutor.
            for other in session_scope(session_factory):
                other.add(_active_session(other, early.id, "s00-r000"))

        return session

    racing = Matcher(redis_client, overlapped_factory, settings)  # type: ignore[arg-type]
    assert racing.run_once() == 0, "the pass is dropped, not half applied"
    assert redis_client.xlen(bus.control_stream("s00-r000")) == 0, "no assign was sent"
    with session_factory() as check:
        entry = check.scalar(select(QueueEntry).where(QueueEntry.user_id == late.id))
        assert entry is not None and entry.status == "waiting"
    # The next pass sees s00-r000 taken and serves the tutor with the other robot.
    assert Matcher(redis_client, session_factory, settings).run_once() == 1
    with session_factory() as check:
        active = check.scalars(
            select(TeleopSession).where(TeleopSession.status == SessionStatus.active)
        ).all()
        assert sorted((s.robot_id, s.user_id) for s in active) == [
            ("s00-r000", early.id),
            ("s00-r001", late.id),
        ]


def _deploy_entry(client: redis.Redis, robot_id: str) -> None:
    """A deploy's entry, written before the robot's shard has applied ``load_policy``."""
    entry = Deployment("policy-1", "v1", "pick_place", "artifacts/policies/p", "pilot-s")
    assert deployments.add(client, {robot_id: entry}) is None


def test_a_robot_being_deployed_is_not_handed_to_a_tutor(
    redis_client: redis.Redis,
    session_factory: sessionmaker[Session],
    settings: Settings,
    db: Session,
) -> None:
    tutor = make_user(db, "tutor")
    service.join(db, tutor, [])
    db.commit()
    # The registry still shows both idle in teleop: the deploy has not reached the shard.
    _robots_online(redis_client, "s00-r000", "s00-r001")
    _deploy_entry(redis_client, "s00-r000")

    assert Matcher(redis_client, session_factory, settings).run_once() == 1
    assert redis_client.xlen(bus.control_stream("s00-r000")) == 0
    with session_factory() as check:
        active = check.scalars(select(TeleopSession)).all()
        assert [(s.robot_id, s.user_id) for s in active] == [("s00-r001", tutor.id)]


def test_a_deploy_between_a_pass_and_its_commit_wins_and_the_tutor_waits(
    redis_client: redis.Redis,
    session_factory: sessionmaker[Session],
    settings: Settings,
    db: Session,
) -> None:
    tutor = make_user(db, "tutor")
    service.join(db, tutor, [])
    db.commit()
    _robots_online(redis_client, "s00-r000")

    def deploy_meanwhile_factory() -> Session:
        session = session_factory()

        @event.listens_for(session, "after_commit", once=True)
        def deployed(*_: object) -> None:
            # A deploy read the sessions before this commit and wrote its entry after the
            # pass had read the deployments.
            _deploy_entry(redis_client, "s00-r000")

        return session

    racing = Matcher(redis_client, deploy_meanwhile_factory, settings)  # type: ignore[arg-type]
    assert racing.run_once() == 0
    assert redis_client.xlen(bus.control_stream("s00-r000")) == 0, "no assign was sent"
    with session_factory() as check:
        session = check.scalars(select(TeleopSession)).one()
        assert session.status == SessionStatus.ended and session.end_reason == "robot deployed"
        entry = check.scalar(select(QueueEntry).where(QueueEntry.user_id == tutor.id))
        assert entry is not None and entry.status == "waiting" and entry.session_id is None
