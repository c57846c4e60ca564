"""Fixtures that start real components: Redis, SQLite/PostgreSQL, the API over HTTP."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import redis
from sqlalchemy.orm import Session

from backend import migrate
from backend.config import Settings
from backend.db import make_engine, make_session_factory
from sim_fleet import bus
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


@pytest.fixture(scope="session")
def migrated_sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One migrated SQLite file with the built-in tasks, made once: each test gets a copy."""
    from backend.db import session_scope
    from backend.seed import seed_tasks

    path = tmp_path_factory.mktemp("template") / "test.db"
    url = f"sqlite:///{path}"
    migrate.upgrade(url)
    engine = make_engine(url)
    for session in session_scope(make_session_factory(engine)):
        seed_tasks(session)
    # Closing the last connection checkpoints the WAL into the file: the copy is whole.
    engine.dispose()
    assert not path.with_name("test.db-wal").exists()
    return path


@pytest.fixture()
def database_url(migrated_sqlite_template: Path, tmp_path: Path) -> str:
    """A migrated SQLite database with the built-in tasks (the migration tests cover PostgreSQL)."""
    path = tmp_path / "test.db"
    shutil.copyfile(migrated_sqlite_template, path)
    return f"sqlite:///{path}"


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
def fleet(settings: Settings, redis_client: redis.Redis) -> Iterator[subprocess.Popen[bytes]]:
    """A real fleet shard process with two robots, sharing the API's storage and Redis."""
    env = {
        **os.environ,
        "DFACTORY_REDIS_URL": str(settings.redis_url),
        "DFACTORY_STORAGE_DIR": str(settings.storage_dir),
        "MUJOCO_GL": "egl",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli", "fleet", "--robots", "2", "--shard", "0"], env=env
    )
    deadline = time.monotonic() + 60
    while redis_client.hlen(bus.ROBOTS_KEY) < 2:
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            raise RuntimeError("fleet shard did not register its robots")
        time.sleep(0.05)
    yield proc
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture()
def http(api: ApiServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=api.url, timeout=10) as client:
        yield client
