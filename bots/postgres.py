"""A throwaway PostgreSQL cluster for a private stack (``dfactory loadtest --postgres``).

`PostgresCluster` runs ``initdb`` and ``pg_ctl`` from the PostgreSQL server package into a
folder of its own, serves one database on a free loopback port (trust authentication, no
fsync: the data lives as long as the run) and removes it all on `stop`. PostgreSQL refuses
to run as root, so as root the cluster belongs to the ``postgres`` system user, as
Debian's package creates it.
"""

from __future__ import annotations

import os
import pwd
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["PostgresCluster", "PostgresMissingError", "find_pg_tool"]

SUPERUSER = "dfactory"
DATABASE = "dfactory"
# Two API replicas (a pool of up to 30 each), the worker, the policy runner and the command
# line's own engines: more than PostgreSQL's default of 100 at a peak.
MAX_CONNECTIONS = 300
START_TIMEOUT_S = 60


class PostgresMissingError(RuntimeError):
    """The PostgreSQL server tools (``initdb``, ``pg_ctl``) are not installed."""


def find_pg_tool(tool: str) -> str:
    """The path of PostgreSQL's `tool`: on ``PATH``, else the newest
    ``/usr/lib/postgresql/<version>/bin/<tool>``.

    Raises:
        PostgresMissingError: not found, with how to install it.
    """
    found = shutil.which(tool)
    if found:
        return found
    candidates = sorted(
        Path("/usr/lib/postgresql").glob(f"*/bin/{tool}"), key=lambda p: int(p.parts[-3])
    )
    if not candidates:
        raise PostgresMissingError(
            f"PostgreSQL's {tool} was not found on PATH or in /usr/lib/postgresql/*/bin: "
            "install the PostgreSQL server (Debian/Ubuntu: apt-get install postgresql)"
        )
    return str(candidates[-1])


@dataclass
class PostgresCluster:
    """One PostgreSQL cluster in `base_dir` (or, as root, a folder ``postgres`` may enter).

    Attributes:
        base_dir: where the cluster's data, socket and log go.
        port: its loopback TCP port; 0 picks a free one on `start`.
        url: the SQLAlchemy URL of its database, once started.
        version: the server's version string (``initdb --version``), once started.
    """

    base_dir: Path
    port: int = 0
    url: str = ""
    version: str = ""
    _prefix: list[str] = field(default_factory=list)
    _owned_dir: Path | None = None

    @property
    def log_path(self) -> Path:
        return self.base_dir / "postgres.log"

    @property
    def pid(self) -> int | None:
        """The postmaster's pid (its backends are its children); None when not running."""
        try:
            return int((self.base_dir / "pgdata" / "postmaster.pid").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            return None

    def start(self) -> str:
        """initdb, start the server, make the database; returns its URL.

        Raises:
            PostgresMissingError: the server tools are not installed.
            RuntimeError: initdb or the server failed (with its output or log).
        """
        from sqlalchemy import create_engine, text

        from kit.redis import free_port

        initdb, pg_ctl = find_pg_tool("initdb"), find_pg_tool("pg_ctl")
        if os.geteuid() == 0:
            try:
                owner = pwd.getpwnam("postgres")
            except KeyError:
                raise PostgresMissingError(
                    "PostgreSQL refuses to run as root and there is no 'postgres' user to run "
                    "it as: install the PostgreSQL server package, or run as another user"
                ) from None
            # A private temp folder of root's is closed to postgres: it gets one of its own.
            self.base_dir = self._owned_dir = Path(tempfile.mkdtemp(prefix="dfactory-pg-"))
            os.chown(self.base_dir, owner.pw_uid, owner.pw_gid)
            self._prefix = ["runuser", "-u", "postgres", "--"]
        self.base_dir.mkdir(parents=True, exist_ok=True)
        self.port = self.port or free_port()
        data, sock = self.base_dir / "pgdata", self.base_dir / "pgsock"
        # "initdb (PostgreSQL) 15.18 (Debian 15.18-0+deb12u1)" → "15.18"
        said = self._run([initdb, "--version"])
        self.version = said.split("(PostgreSQL)", 1)[-1].split()[0] if said.split() else ""
        self._run([initdb, "-D", str(data), "-U", SUPERUSER, "--auth=trust", "-E", "UTF8"])
        self._run(["mkdir", "-p", str(sock)])
        options = (
            f"-p {self.port} -k {sock} -c listen_addresses=127.0.0.1 -c fsync=off"
            f" -c max_connections={MAX_CONNECTIONS}"
        )
        wait = ["-w", "-t", str(START_TIMEOUT_S), "-l", str(self.log_path)]
        self._run([pg_ctl, "-D", str(data), *wait, "-o", options, "start"])
        server = f"postgresql+psycopg://{SUPERUSER}@127.0.0.1:{self.port}"
        admin = create_engine(f"{server}/postgres", isolation_level="AUTOCOMMIT")
        try:
            with admin.connect() as conn:
                conn.execute(text(f'CREATE DATABASE "{DATABASE}"'))
        finally:
            admin.dispose()
        self.url = f"{server}/{DATABASE}"
        return self.url

    def stop(self) -> None:
        """Stop the server at once (its data is thrown away) and remove a folder it made."""
        data = self.base_dir / "pgdata"
        if (data / "postmaster.pid").exists():
            subprocess.run(
                [*self._prefix, find_pg_tool("pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
                capture_output=True,
                check=False,
            )
        if self._owned_dir is not None:
            shutil.rmtree(self._owned_dir, ignore_errors=True)
            self._owned_dir = None

    def _run(self, argv: list[str]) -> str:
        proc = subprocess.run([*self._prefix, *argv], capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            log = (
                self.log_path.read_text(errors="replace")[-2000:] if self.log_path.exists() else ""
            )
            raise RuntimeError(
                f"{Path(argv[0]).name} failed ({proc.returncode}): "
                f"{(proc.stderr or proc.stdout)[-2000:]}{log}"
            )
        return proc.stdout
