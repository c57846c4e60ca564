"""Real services for tests: a Redis server, a throwaway PostgreSQL cluster, the API over HTTP."""

from __future__ import annotations

import contextlib
import os
import pwd
import secrets
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import uvicorn

from backend.config import Settings
from kit.redis import free_port, start_redis_server


@contextlib.contextmanager
def redis_server(data_dir: Path) -> Iterator[str]:
    """A Redis with a password, as `dfactory up` runs it; yields its URL (password included)."""
    port = free_port()
    password = secrets.token_urlsafe(24)
    proc = start_redis_server(port, data_dir, password=password)
    try:
        yield f"redis://:{password}@127.0.0.1:{port}/0"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _pg_bin(tool: str) -> str:
    found = shutil.which(tool)
    if found:
        return found
    candidates = sorted(Path("/usr/lib/postgresql").glob(f"*/bin/{tool}"))
    if not candidates:
        raise FileNotFoundError(
            f"PostgreSQL's {tool} not found: install Debian's postgresql (make test does)"
        )
    return str(candidates[-1])


@contextlib.contextmanager
def postgres_cluster(base_dir: Path) -> Iterator[str]:
    """Start a throwaway PostgreSQL cluster; yields a superuser SQLAlchemy URL.

    PostgreSQL refuses to run as root, so as root the cluster belongs to the
    ``postgres`` system user (created by Debian's package).
    """
    prefix: list[str] = []
    if os.geteuid() == 0:
        # pytest's temp dirs are private to root; the cluster needs a folder postgres can enter.
        base_dir = Path(tempfile.mkdtemp(prefix="dfactory-pg-"))
        owner = pwd.getpwnam("postgres")
        os.chown(base_dir, owner.pw_uid, owner.pw_gid)
        prefix = ["runuser", "-u", "postgres", "--"]
    data = base_dir / "pgdata"
    sock = base_dir / "pgsock"
    port = free_port()
    subprocess.run(
        [
            *prefix,
            _pg_bin("initdb"),
            "-D",
            str(data),
            "-U",
            "dfactory",
            "--auth=trust",
            "-E",
            "UTF8",
        ],
        check=True,
        capture_output=True,
    )
    subprocess.run([*prefix, "mkdir", "-p", str(sock)], check=True)
    subprocess.run(
        [
            *prefix,
            _pg_bin("pg_ctl"),
            "-D",
            str(data),
            "-w",
            "-l",
            str(base_dir / "pg.log"),
            "-o",
            f"-p {port} -k {sock} -c listen_addresses=127.0.0.1 -c fsync=off",
            "start",
        ],
        check=True,
        capture_output=True,
    )
    try:
        yield f"postgresql+psycopg://dfactory@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run(
            [*prefix, _pg_bin("pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
            capture_output=True,
        )
        if prefix:
            shutil.rmtree(base_dir, ignore_errors=True)


class ApiServer:
    """The real FastAPI app served by uvicorn on a free loopback port, in a thread."""

    def __init__(self, settings: Settings) -> None:
        from backend.app import create_app
        from cli.main import forwarded_header_options, uvicorn_log_config

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        # Forwarded headers and uvicorn's logging are handled as `dfactory api` handles them.
        config = uvicorn.Config(
            create_app(settings),
            host="127.0.0.1",
            port=self.port,
            log_level="warning",
            log_config=uvicorn_log_config(),
            **forwarded_header_options(settings),
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> ApiServer:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("API server did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
