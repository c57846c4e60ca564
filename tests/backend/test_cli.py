"""Misconfiguration stops start-up with one clear line (a running `dfactory up` and its
children: test_stack_supervision.py)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from backend.config import Settings
from kit.redis import free_port

DFACTORY = [sys.executable, "-m", "cli"]


def _env(tmp_path: Path, **overrides: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    env.update(
        DFACTORY_DATABASE_URL=f"sqlite:///{tmp_path / 'db.sqlite'}",
        DFACTORY_STORAGE_DIR=str(tmp_path / "storage"),
        DFACTORY_PORT=str(free_port()),
        DFACTORY_EMBEDDED_REDIS_PORT=str(free_port()),
        MUJOCO_GL="egl",
    )
    env.update(overrides)
    return env


def _run(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*DFACTORY, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=60
    )


def _one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_malformed_setting_names_the_variable(tmp_path: Path) -> None:
    line = _one_error_line(_run(["api"], _env(tmp_path, DFACTORY_PORT="eighty"), tmp_path))
    assert "DFACTORY_PORT" in line


def test_unreachable_redis_is_one_line(tmp_path: Path) -> None:
    env = _env(tmp_path, DFACTORY_REDIS_URL=f"redis://127.0.0.1:{free_port()}/0")
    line = _one_error_line(_run(["api"], env, tmp_path))
    assert "cannot reach Redis" in line and "DFACTORY_REDIS_URL" in line


def test_unreachable_database_is_one_line(tmp_path: Path, redis_url: str) -> None:
    env = _env(
        tmp_path,
        DFACTORY_REDIS_URL=redis_url,
        DFACTORY_DATABASE_URL=f"postgresql://nobody@127.0.0.1:{free_port()}/nothing",
    )
    line = _one_error_line(_run(["api"], env, tmp_path))
    assert "cannot reach the database" in line and "DFACTORY_DATABASE_URL" in line


def test_port_in_use_is_one_line(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        line = _one_error_line(_run(["up"], _env(tmp_path, DFACTORY_PORT=str(port)), tmp_path))
    assert f"port {port}" in line and "already in use" in line


def test_default_secret_refused_in_production() -> None:
    with pytest.raises(ValidationError, match="DFACTORY_SECRET_KEY"):
        Settings(environment="production")
    assert Settings(environment="production", secret_key="x" * 32).environment == "production"
