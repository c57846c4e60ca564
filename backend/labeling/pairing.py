"""Which two episodes a labeler compares next. Pure, no I/O.

``next_pair`` is the one place pairs are chosen, so active selection (pairs whose outcome
is most uncertain under the current reward model) can replace random pairing later
without touching the queue.
"""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Collection, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class PairCandidate:
    """An episode the labeler may be shown, with its current comparisons by anyone."""

    episode_id: str
    comparisons: int


def pair_key(a: str, b: str) -> str:
    """The unordered pair as stored: ``"a|b"`` with a < b."""
    low, high = sorted((a, b))
    return f"{low}|{high}"


def _judged_with(judged: Collection[frozenset[str]]) -> dict[str, set[str]]:
    partners: dict[str, set[str]] = defaultdict(set)
    for pair in judged:
        if len(pair) == 2:
            a, b = tuple(pair)
            partners[a].add(b)
            partners[b].add(a)
    return partners


def next_pair(
    candidates: Sequence[PairCandidate],
    comparisons: Collection[frozenset[str]],
    rng: random.Random,
    *,
    target: int,
) -> tuple[str, str] | None:
    """The next (left, right) pair for one labeler, or None when there is none.

    ``candidates`` are the episodes of one task the labeler may see (their own teleop
    episodes already left out); ``comparisons`` the unordered pairs this labeler has already
    judged. The first episode is drawn at random among the least-compared candidates below
    ``target``; its partner at random among the least-compared candidates it has not been
    judged against by this labeler. Which one is shown left is random too, so a position
    bias of the labeler cancels out.
    """
    judged = _judged_with(comparisons)
    below = [c for c in candidates if c.comparisons < target]
    rng.shuffle(below)
    below.sort(key=lambda c: c.comparisons)  # stable: random among equals
    for first in below:
        taken = judged.get(first.episode_id, set())
        partners = [
            c for c in candidates if c.episode_id != first.episode_id and c.episode_id not in taken
        ]
        if not partners:
            continue
        fewest = min(c.comparisons for c in partners)
        second = rng.choice([c for c in partners if c.comparisons == fewest])
        if rng.random() < 0.5:
            return first.episode_id, second.episode_id
        return second.episode_id, first.episode_id
    return None


def pairable(
    candidates: Sequence[PairCandidate], comparisons: Collection[frozenset[str]], *, target: int
) -> int:
    """How many candidates below ``target`` this labeler could still be shown in a new pair."""
    judged = _judged_with(comparisons)
    ids = {c.episode_id for c in candidates}
    return sum(
        1
        for c in candidates
        if c.comparisons < target and len(ids) - 1 > len(judged.get(c.episode_id, set()) & ids)
    )
