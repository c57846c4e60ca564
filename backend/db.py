"""Database engine, ORM base and the per-request session.

One session per request, committed in one place (``get_db``); services only ``flush()``.
SQLite gets WAL, foreign keys and a busy timeout on every connection so the API,
workers and fleet-event consumer can share one file safely; the writers of one process
take turns in arrival order (``backend.sqlite_writers``).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Iterator
from typing import Any

from sqlalchemy import DateTime, MetaData, create_engine, event
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker
from sqlalchemy.types import TypeDecorator

from backend.sqlite_writers import TurnTakingConnection

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}
# How long a write waits for SQLite's lock [s]: for its turn among this process's writers,
# then for other processes' writers.
BUSY_TIMEOUT_S = 10.0


class UTCDateTime(TypeDecorator[dt.datetime]):
    """Timezone-aware UTC datetimes on every backend (SQLite stores naive values)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given; use datetime.now(UTC)")
        return value.astimezone(dt.UTC)

    def process_result_value(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    # The busy timeout is the connection's ``timeout`` (sqlite3.connect sets it).
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.close()


def make_engine(database_url: str, *, busy_timeout_s: float = BUSY_TIMEOUT_S) -> Engine:
    """Build an engine; for SQLite the parent folder is created and pragmas set on connect.

    A SQLite write waits up to ``busy_timeout_s`` [s] for its turn among the process's
    writers (``backend.sqlite_writers``), then as long again for other processes' writers;
    after that it fails with ``OperationalError: database is locked``.
    """
    if database_url.startswith("sqlite"):
        from pathlib import Path

        path = database_url.split("///", 1)[-1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        # The pool matches the API's thread pool (40), so a burst of requests waits for its
        # turn to write rather than failing to get a connection.
        engine = create_engine(
            database_url,
            connect_args={
                "check_same_thread": False,
                "timeout": busy_timeout_s,
                "factory": TurnTakingConnection,
            },
            pool_size=20,
            max_overflow=30,
        )
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(database_url, pool_pre_ping=True, pool_size=10, max_overflow=20)


def write_at_commit(db: Session, change: Callable[[], None]) -> None:
    """Make ``change`` (to objects of ``db``) when its transaction commits, not now.

    For bookkeeping that may wait (an API token's last use): made at once, it would be
    flushed by the next query and keep SQLite's one write lock for the rest of the request;
    made at commit, the lock is held for the commit alone. Dropped on rollback.
    """
    db.info.setdefault("at_commit", []).append(change)


def _changes_at_commit(session: Session) -> None:
    for change in session.info.pop("at_commit", []):
        change()


def _drop_changes(session: Session, _transaction: Any) -> None:
    session.info.pop("at_commit", None)


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    factory = sessionmaker(bind=engine, expire_on_commit=False)
    # ``before_commit`` runs before the commit's final flush, which writes the changes.
    event.listen(factory, "before_commit", _changes_at_commit)
    event.listen(factory, "after_soft_rollback", _drop_changes)
    return factory


def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """Yield a session, commit on success, roll back on error."""
    session = factory()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
