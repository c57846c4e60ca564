"""Which layout seeds train policies and which evaluate them: two disjoint ranges.

A task's layout is drawn from ``numpy.random.default_rng(seed)``. Every episode a policy can
learn from is laid out from a seed below `TRAINING_SEED_STOP` (2^32): the fleet draws
4-byte random seeds for its resets, and the bot tutors' recorded demonstrations
(`bots.demonstrations`) use small counters. Evaluation rolls policies out on seeds
from `EVALUATION_SEED_START` (also 2^32) up to `EVALUATION_SEED_STOP`, so no evaluation
layout is ever one a policy was trained on, and a seed range names the same held-out
layouts on every machine.
"""

from __future__ import annotations

TRAINING_SEED_STOP = 2**32
EVALUATION_SEED_START = TRAINING_SEED_STOP
EVALUATION_SEED_STOP = 2**33


def is_training_seed(seed: int) -> bool:
    """Whether ``seed`` lies in the range that demonstrations and fleet resets draw from."""
    return 0 <= seed < TRAINING_SEED_STOP


def evaluation_seeds(start: int, count: int) -> list[int]:
    """``count`` consecutive held-out seeds from ``start``.

    Raises:
        ValueError: when the range leaves [EVALUATION_SEED_START, EVALUATION_SEED_STOP) or
            ``count`` is not positive.
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    if not EVALUATION_SEED_START <= start <= EVALUATION_SEED_STOP - count:
        raise ValueError(
            f"evaluation seeds {start}..{start + count - 1} leave the held-out range "
            f"[{EVALUATION_SEED_START}, {EVALUATION_SEED_STOP})"
        )
    return list(range(start, start + count))
