"""The process entry point of ``dfactory fleet``: one shard until SIGTERM/SIGINT."""

from __future__ import annotations

import logging
import signal
from pathlib import Path
from typing import Any

import redis

from sim_fleet.collector import freeze_long_lived
from sim_fleet.recording.process import RecorderDied
from sim_fleet.shard.shard import Shard

log = logging.getLogger("dfactory.fleet")


def run_shard(
    settings: Any,
    *,
    n_robots: int,
    shard: int,
    speed: float = 1.0,
    control_hz: float | None = None,
) -> int:
    """Entry point of ``dfactory fleet``: run until SIGTERM/SIGINT; returns the exit status."""
    logging.basicConfig(level=logging.WARNING)
    client = redis.Redis.from_url(settings.require_redis_url())
    instance = Shard(
        client,
        shard=shard,
        n_robots=n_robots,
        episodes_dir=Path(settings.storage_dir) / "episodes",
        control_hz=settings.fleet_control_hz if control_hz is None else control_hz,
        speed=speed,
        render_budget_ms=settings.fleet_render_budget_ms,
    )

    def on_signal(_signum: int, _frame: object) -> None:
        instance.stop_requested = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    instance.start()
    freeze_long_lived()
    try:
        instance.run()
    except RecorderDied as exc:
        # Episodes in flight stay partial; the restarted shard recovers them.
        log.error("stopping: %s", exc)
        return 1
    finally:
        instance.close()
    return 0
