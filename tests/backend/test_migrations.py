"""Migrations are the only way the schema is made, on SQLite and PostgreSQL alike."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, text

from backend import migrate
from backend.all_models import metadata
from backend.db import make_engine

EXPECTED_TABLES = {"user", "user_session", "api_token", "robot", "task", "episode"}


def test_upgrade_creates_schema_matching_models(any_database_url: str) -> None:
    migrate.upgrade(any_database_url)
    engine = make_engine(any_database_url)
    with engine.connect() as conn:
        tables = set(inspect(conn).get_table_names())
        assert EXPECTED_TABLES <= tables
        diff = compare_metadata(MigrationContext.configure(conn), metadata)
        assert diff == [], f"models and migrations disagree: {diff}"
    engine.dispose()


def test_downgrade_to_base_and_up_again(any_database_url: str) -> None:
    migrate.upgrade(any_database_url)
    migrate.downgrade(any_database_url, "base")
    engine = make_engine(any_database_url)
    with engine.connect() as conn:
        assert EXPECTED_TABLES.isdisjoint(inspect(conn).get_table_names())
    migrate.upgrade(any_database_url)
    with engine.connect() as conn:
        assert EXPECTED_TABLES <= set(inspect(conn).get_table_names())
    engine.dispose()


def test_sqlite_connections_use_wal_and_foreign_keys(database_url: str) -> None:
    engine = make_engine(database_url)
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert conn.execute(text("PRAGMA busy_timeout")).scalar() == 10000
    engine.dispose()
