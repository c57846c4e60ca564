"""Cyclic garbage collector settings for the processes on a tutor's latency path: the fleet
shard, the API server and bot tutors.

A full collection walks every object a process holds. With its libraries loaded (FastAPI,
SQLAlchemy, pydantic, numpy, MuJoCo) that is over 100 000 objects and 40–55 ms on one core,
and every message in flight waits for it. Objects alive once a process has started (modules,
the app, models, buffers) live as long as the process, so they are frozen out of the
collector's reach and later collections only walk what was created since.
"""

from __future__ import annotations

import gc

# Allocations between young-generation collections (CPython's default is 700).
GEN0_THRESHOLD = 50_000


def freeze_long_lived() -> None:
    """Process-wide: collect once, freeze every surviving object, collect less often.

    For a process that has finished starting up and is about to serve; not for one that
    hosts unrelated work (a test runner), whose frozen objects would never be freed.
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(GEN0_THRESHOLD, 20, 100)
