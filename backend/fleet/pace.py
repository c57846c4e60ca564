"""Whether the fleet's shards keep real time, for the operator's console: pure, no I/O.

`PaceWatch` is fed the shards' heartbeats (``fleet:shards`` entries, one per shard and
second) and answers with the lines ``dfactory up`` prints: one when a shard has run behind
real time over a whole window, one when it keeps real time again. A slow machine with too
many robots is then said in words where the operator looks, not only on the dashboard.
"""

from __future__ import annotations

import statistics
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

# A shard is behind when the median of its real-time factors over WINDOW_S is below BEHIND.
BEHIND = 0.9
# ... and keeps real time again once that median is back at RECOVERED or above.
RECOVERED = 0.97
WINDOW_S = 30.0
# The window must be this full (heartbeats come once a second) before it is judged.
MIN_SAMPLES = 20


@dataclass
class _ShardPace:
    samples: deque[tuple[float, float]] = field(default_factory=deque)  # (at [s], factor)
    behind: bool = False


class PaceWatch:
    """Follows each shard's real-time factor and says when one falls behind or recovers."""

    def __init__(self) -> None:
        self._shards: dict[int, _ShardPace] = {}

    def observe(self, statuses: Iterable[Mapping[str, Any]]) -> list[str]:
        """Feed the shards' current heartbeats; the lines to print now (often none).

        Each status is a shard's ``fleet:shards`` entry: ``shard``, ``heartbeat_at`` (UNIX
        time [s]), ``real_time_factor`` (sim seconds per wall second, absent before its
        first full period) and ``driven`` (robots driven). A heartbeat already seen is
        skipped, so polling faster than once a second counts each period once.
        """
        lines: list[str] = []
        for status in statuses:
            factor, at = status.get("real_time_factor"), status.get("heartbeat_at")
            if factor is None or at is None:
                continue
            shard = int(status.get("shard", 0))
            pace, at = self._shards.setdefault(shard, _ShardPace()), float(at)
            if pace.samples and pace.samples[-1][0] == at:
                continue  # the newest sample is this heartbeat's
            pace.samples.append((at, float(factor)))
            while pace.samples[0][0] < at - WINDOW_S:
                pace.samples.popleft()
            if len(pace.samples) < MIN_SAMPLES:
                continue
            median = statistics.median(f for _, f in pace.samples)
            driven = int(status.get("driven", 0))
            if not pace.behind and median < BEHIND:
                pace.behind = True
                lines.append(
                    f"fleet shard {shard} runs at {median:.2f}x real time (median of the last "
                    f"{WINDOW_S:.0f} s, {driven} robots driven): this machine has too few "
                    "cores for them; fewer robots (DFACTORY_FLEET_SIZE), a lower control rate "
                    "(DFACTORY_FLEET_CONTROL_HZ) or more cores keep real time"
                )
            elif pace.behind and median >= RECOVERED:
                pace.behind = False
                lines.append(f"fleet shard {shard} keeps real time again ({median:.2f}x)")
        return lines
