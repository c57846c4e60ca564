"""A real ``dfactory viewer`` process for tests, registered in the test Redis."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import IO

import redis

from backend.config import Settings
from kit.redis import free_port
from viewer import registry


@contextlib.contextmanager
def viewer_process(
    settings: Settings, client: redis.Redis, *, stderr: IO[bytes] | None = None
) -> Iterator[str]:
    """Start a viewer on a free port; yields its ``ws://`` URL once it is registered. Its
    stderr goes to ``stderr`` when given (a process started in a fixture escapes capfd)."""
    port = free_port()
    env = {
        **os.environ,
        "DFACTORY_REDIS_URL": str(settings.redis_url),
        "DFACTORY_SECRET_KEY": settings.secret_key,
    }
    argv = [sys.executable, "-m", "cli", "viewer", "--host", "127.0.0.1"]
    proc = subprocess.Popen(
        [*argv, "--port", str(port)], env=env, stdout=subprocess.DEVNULL, stderr=stderr
    )
    url = f"ws://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while not client.hexists(registry.REGISTRY_KEY, url):
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            raise RuntimeError("the viewer process did not register")
        time.sleep(0.05)
    try:
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
