"""Fixtures that start real components: Redis, SQLite/PostgreSQL, the API over HTTP."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import redis
from sqlalchemy.orm import Session

from backend import migrate
from backend.config import Settings
from backend.db import make_engine, make_session_factory
from tests.services import ApiServer, postgres_cluster, redis_server

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def redis_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with redis_server(tmp_path_factory.mktemp("redis")) as url:
        yield url


@pytest.fixture()
def redis_client(redis_url: str) -> Iterator[redis.Redis]:
    client = redis.Redis.from_url(redis_url)
    client.flushdb()
    yield client
    client.flushdb()
    client.close()


@pytest.fixture(scope="session")
def postgres_server_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with postgres_cluster(tmp_path_factory.mktemp("pg")) as url:
        yield url


_db_counter = 0


def _fresh_postgres_db(server_url: str) -> str:
    global _db_counter
    from sqlalchemy import create_engine, text

    _db_counter += 1
    name = f"dfactory_test_{os.getpid()}_{_db_counter}"
    admin = create_engine(server_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return server_url.rsplit("/", 1)[0] + f"/{name}"


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def any_database_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """An empty database on each backend the project supports."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'test.db'}"
    return _fresh_postgres_db(request.getfixturevalue("postgres_server_url"))


@pytest.fixture()
def database_url(tmp_path: Path) -> str:
    """A migrated SQLite database (most tests; the migration tests cover PostgreSQL)."""
    url = f"sqlite:///{tmp_path / 'test.db'}"
    migrate.upgrade(url)
    return url


@pytest.fixture()
def db(database_url: str) -> Iterator[Session]:
    engine = make_engine(database_url)
    session = make_session_factory(engine)()
    yield session
    session.close()
    engine.dispose()


@pytest.fixture()
def settings(database_url: str, redis_url: str, tmp_path: Path) -> Settings:
    return Settings(
        environment="test",
        database_url=database_url,
        redis_url=redis_url,
        storage_dir=tmp_path / "storage",
        login_attempts_per_minute=5,
    )


@pytest.fixture()
def api(settings: Settings, redis_client: redis.Redis) -> Iterator[ApiServer]:
    with ApiServer(settings) as server:
        yield server


@pytest.fixture()
def http(api: ApiServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=api.url, timeout=10) as client:
        yield client
