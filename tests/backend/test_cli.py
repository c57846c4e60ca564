"""Misconfiguration stops start-up with one clear line; `dfactory up` supervises its children."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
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


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid``, read from /proc."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        children = {child for child, parent in parents.items() if parent in frontier}
        found |= children
        frontier = children
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _close(proc: subprocess.Popen[str]) -> None:
    if proc.stdout is not None:
        proc.stdout.close()


def _start_stack(tmp_path: Path) -> tuple[subprocess.Popen[str], dict[str, str], list[str]]:
    env = _env(tmp_path, DFACTORY_FLEET_ROBOTS="2")
    proc = subprocess.Popen(
        [*DFACTORY, "up"], env=env, cwd=tmp_path, stdout=subprocess.PIPE, text=True
    )
    lines: list[str] = []
    deadline = time.monotonic() + 120
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("Ctrl-C"):
            return proc, env, lines
    proc.kill()
    proc.wait()
    _close(proc)
    raise AssertionError(f"stack did not come up: {''.join(lines)}")


@pytest.mark.slow
def test_up_runs_a_healthy_stack_and_ctrl_c_leaves_nothing(tmp_path: Path) -> None:
    proc, env, lines = _start_stack(tmp_path)
    try:
        url = f"http://127.0.0.1:{env['DFACTORY_PORT']}"
        assert any(url in line for line in lines), lines
        report = httpx.get(f"{url}/api/health", timeout=5).json()
        assert report["status"] == "ok", report
        assert report["components"]["fleet"]["detail"]["robots_online"] == 2
        assert report["components"]["workers"]["detail"]["workers"]
        password = next(line for line in lines if "admin /" in line).split("admin / ")[1].split()[0]
        login = httpx.post(
            f"{url}/api/auth/login", json={"username": "admin", "password": password}, timeout=5
        )
        assert login.status_code == 200
        tree = _descendants(proc.pid)
        assert len(tree) >= 4, "redis, api, worker and fleet run as children"
    finally:
        proc.send_signal(signal.SIGINT)
        status = proc.wait(timeout=30)
        _close(proc)
    assert status == 0
    assert [pid for pid in tree if _alive(pid)] == [], "no child outlives the stack"
