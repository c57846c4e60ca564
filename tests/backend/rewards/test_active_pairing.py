"""next_pair_active: coverage first, then the most informative pair, never a repeat."""

from __future__ import annotations

import random
from collections import Counter

import numpy as np
import pytest

from backend.labeling.pairing import PairCandidate
from backend.rewards.active_pairing import next_pair_active, pair_information
from backend.rewards.ratings import Rating


def _candidates(**counts: int) -> list[PairCandidate]:
    return [PairCandidate(episode_id, n) for episode_id, n in counts.items()]


def test_an_episode_below_coverage_is_compared_first() -> None:
    candidates = _candidates(a=4, b=4, c=0, d=5)
    ratings = {"a": Rating(0.0, 1.0), "b": Rating(0.0, 1.0), "d": Rating(3.0, 0.3)}
    for seed in range(30):
        pair = next_pair_active(candidates, ratings, [], random.Random(seed), target=10)
        assert pair is not None and "c" in pair


def test_the_most_informative_pair_is_chosen_once_all_are_covered() -> None:
    candidates = _candidates(a=3, b=3, c=3, d=3)
    ratings = {
        "a": Rating(0.0, 1.2),  # a and b: close and both uncertain
        "b": Rating(0.1, 1.1),
        "c": Rating(4.0, 0.3),  # far from everyone, and well known
        "d": Rating(-4.0, 0.3),
    }
    for seed in range(30):
        pair = next_pair_active(candidates, ratings, [], random.Random(seed), target=10)
        assert pair is not None and set(pair) == {"a", "b"}


def test_a_judged_pair_is_never_offered_again_until_none_is_left() -> None:
    candidates = _candidates(a=0, b=0, c=0, d=0)
    rng = random.Random(0)
    judged: list[frozenset[str]] = []
    while (pair := next_pair_active(candidates, {}, judged, rng, target=10)) is not None:
        assert frozenset(pair) not in judged
        judged.append(frozenset(pair))
    assert len(judged) == 6  # every pair of four, once


def test_one_of_the_two_is_below_target() -> None:
    candidates = _candidates(a=3, b=3, c=1)
    for seed in range(20):
        pair = next_pair_active(candidates, {}, [], random.Random(seed), target=3)
        assert pair is not None and "c" in pair
    assert next_pair_active(_candidates(a=3, b=4), {}, [], random.Random(0), target=3) is None
    assert next_pair_active(_candidates(a=0), {}, [], random.Random(0), target=3) is None
    assert next_pair_active([], {}, [], random.Random(0), target=3) is None


def test_ties_and_sides_are_random() -> None:
    candidates = _candidates(a=1, b=1, c=1, d=1)  # all alike: every pair ties
    pairs = Counter(
        next_pair_active(candidates, {}, [], random.Random(seed), target=5) for seed in range(200)
    )
    assert len({frozenset(p) for p in pairs if p}) == 6
    lefts = Counter(p[0] for p in pairs.elements() if p)
    assert set(lefts) == {"a", "b", "c", "d"}


def test_pair_information_prefers_uncertain_close_pairs() -> None:
    info = pair_information([0.0, 0.0, 0.0, 3.0], [1.0, 1.0, 0.2, 1.0])
    assert info.shape == (4, 4)
    np.testing.assert_allclose(info, info.T)
    assert (np.diag(info) == 0).all()
    assert info[0, 1] > info[0, 2]  # less certain
    assert info[0, 1] > info[0, 3]  # closer
    # Equal ratings, s² = 2: ½ · ¼ · 2
    assert info[0, 1] == pytest.approx(0.25)
    with pytest.raises(ValueError, match=r"mu \(n,\) and sigma \(n,\)"):
        pair_information([0.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="coverage"):
        next_pair_active(_candidates(a=0, b=0), {}, [], random.Random(0), target=1, coverage=-1)
