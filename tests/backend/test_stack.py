"""The supervisor's restart rule, on real processes and an injected clock."""

from __future__ import annotations

import subprocess
import sys

import pytest

from backend.config import Settings
from backend.stack import HEALTHY_AFTER_S, MAX_RESTART_DELAY_S, Stack

CRASHES = [sys.executable, "-c", "raise SystemExit(3)"]
RUNS = [sys.executable, "-c", "import time; time.sleep(60)"]


def _dead(stack: Stack, name: str) -> None:
    child = next(c for c in stack.children if c.name == name)
    child.proc.wait(timeout=10)


def test_a_crashing_child_is_restarted_with_growing_back_off_and_others_keep_running(
    settings: Settings, capsys: pytest.CaptureFixture[str]
) -> None:
    stack = Stack(settings)
    steady = stack.spawn("api", RUNS, {})
    crashing = stack.spawn("fleet shard 0", CRASHES, {})
    steady_pid = steady.proc.pid
    try:
        now = crashing.started_at
        delays = []
        for _ in range(8):
            _dead(stack, "fleet shard 0")
            stack.supervise_once(now)
            assert crashing.restart_at is not None
            delays.append(round(crashing.restart_at - now, 3))
            pid = crashing.proc.pid
            stack.supervise_once(crashing.restart_at - 0.01)  # not yet
            assert crashing.proc.pid == pid
            now = crashing.restart_at
            stack.supervise_once(now)
            assert crashing.proc.pid != pid and crashing.restart_at is None
        assert delays == [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, MAX_RESTART_DELAY_S, MAX_RESTART_DELAY_S]
        err = capsys.readouterr().err.splitlines()
        assert err[0] == "fleet shard 0 exited with status 3; restarting in 0.5 s (restart 1)"
        assert err[1].startswith("fleet shard 0 started again (pid ")
        assert err[2] == "fleet shard 0 exited with status 3; restarting in 1.0 s (restart 2)"

        # A child that ran for a while before dying starts over at the shortest back-off.
        _dead(stack, "fleet shard 0")
        stack.supervise_once(now + HEALTHY_AFTER_S)
        assert crashing.restart_at == pytest.approx(now + HEALTHY_AFTER_S + 0.5)
        assert crashing.restarts == 1
        assert steady.proc.poll() is None and steady.proc.pid == steady_pid
    finally:
        stack.stop()
    assert all(c.proc.poll() is not None for c in stack.children)


def test_a_child_that_cannot_be_started_is_tried_again_later(
    settings: Settings, capsys: pytest.CaptureFixture[str]
) -> None:
    attempts = []

    def launch() -> subprocess.Popen[bytes]:
        attempts.append(1)
        if len(attempts) == 2:
            raise RuntimeError("redis-server exited with status 1")
        return subprocess.Popen(CRASHES)

    stack = Stack(settings)
    child = stack.adopt("redis", launch)
    try:
        now = child.started_at
        child.proc.wait(timeout=10)
        stack.supervise_once(now)
        stack.supervise_once(now + 0.5)  # this launch fails
        assert child.restart_at == pytest.approx(now + 1.5)
        assert "redis did not start (redis-server exited with status 1); restarting in 1.0 s" in (
            capsys.readouterr().err
        )
        stack.supervise_once(now + 1.5)
        assert len(attempts) == 3 and child.restart_at is None
    finally:
        stack.stop()
