"""A fleet shard: one process that owns K robots and steps them on a fixed clock.

Its parts, each with one job:

- `shard`: the `Shard` and its tick loop, which reads top to bottom (`Shard.step_once`);
- `clock`: tick pacing on a per-shard phase, lateness and timing stats;
- `bus_io`: the Redis transport (commands and control requests in, states out);
- `states`: the state messages of a group of robots, written as PUBLISH commands;
- `commands`: bus commands checked and mapped to robot commands (the teleop clutch);
- `control`: the control-request state machine (assign, release, takeover, handback, …);
- `episodes`: the episode lifecycle (start, record, detect, finish, announce);
- `outbox`: events onto ``fleet:events`` and the pending-event files behind them;
- `slot`, `rates`: one robot's control-plane state; the shard's rates;
- `entry`: the process entry point `run_shard`.

Messages on the bus follow `sim_fleet.contract`.
"""

from __future__ import annotations

from sim_fleet.shard.clock import tick_phase
from sim_fleet.shard.control import checked_layout
from sim_fleet.shard.entry import run_shard
from sim_fleet.shard.episodes import policy_budget_s
from sim_fleet.shard.outbox import PENDING_EVENT_SUFFIX, write_pending_event
from sim_fleet.shard.rates import (
    CONTROL_SWEEP_HZ,
    DEFAULT_CONTROL_HZ,
    HEARTBEAT_PERIOD_S,
    IDLE_STATE_HZ,
    MAX_SEQ,
    MODEL_VERSION,
    PILOT_SILENCE_S,
    PROGRESS_EVERY,
    RECORD_HZ,
    REST_SETTLE_S,
    REST_STEP_HZ,
    STATE_GROUP,
    STATE_MIN_HZ,
)
from sim_fleet.shard.shard import Shard
from sim_fleet.shard.slot import RobotSlot

__all__ = [
    "CONTROL_SWEEP_HZ",
    "DEFAULT_CONTROL_HZ",
    "HEARTBEAT_PERIOD_S",
    "IDLE_STATE_HZ",
    "MAX_SEQ",
    "MODEL_VERSION",
    "PENDING_EVENT_SUFFIX",
    "PILOT_SILENCE_S",
    "PROGRESS_EVERY",
    "RECORD_HZ",
    "REST_SETTLE_S",
    "REST_STEP_HZ",
    "STATE_GROUP",
    "STATE_MIN_HZ",
    "RobotSlot",
    "Shard",
    "checked_layout",
    "policy_budget_s",
    "run_shard",
    "tick_phase",
    "write_pending_event",
]
