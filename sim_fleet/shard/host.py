"""What the shard's parts (`control`, `episodes`) may use of the shard that holds them.

A structural type, so the parts depend on this list and not on ``Shard`` itself (whose
module imports them): the package has no import circle.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol

import redis

from sim_fleet.cameras import CameraRig
from sim_fleet.recording.process import RecorderProcess
from sim_fleet.shard.slot import RobotSlot
from sim_fleet.tasks.needs_help import HelpConfig
from sim_fleet.world import World


class ShardHost(Protocol):
    """The shard's state and operations its parts share.

    Attributes:
        shard: the shard's number; tick: ticks since the start; period_s: one tick [s];
        record_every: ticks per recorded frame.
    """

    client: redis.Redis
    shard: int
    world: World
    slots: list[RobotSlot]
    by_id: dict[str, RobotSlot]
    cameras: CameraRig
    recorder: RecorderProcess
    help_config: HelpConfig
    tick: int
    period_s: float
    record_every: int
    _finisher: ThreadPoolExecutor

    def reset(self, slot: RobotSlot, task: str | None, seed: int) -> None: ...

    def hold_arms(self, slot: RobotSlot) -> None: ...

    @staticmethod
    def new_seed() -> int: ...

    def emit_fault(
        self, rid: str, reason: str, writes: redis.Redis | None = None, **fields: Any
    ) -> None: ...

    def registry_entry(self, slot: RobotSlot) -> bytes: ...
