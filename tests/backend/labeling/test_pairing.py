"""next_pair: random among the least-compared, never a pair the labeler already judged."""

from __future__ import annotations

import random
from collections import Counter

from backend.labeling.pairing import PairCandidate, next_pair, pair_key


def _candidates(**counts: int) -> list[PairCandidate]:
    return [PairCandidate(episode_id, n) for episode_id, n in counts.items()]


def test_the_pair_is_drawn_from_the_least_compared_episodes() -> None:
    candidates = _candidates(a=0, b=0, c=3, d=5)
    for seed in range(50):
        pair = next_pair(candidates, [], random.Random(seed), target=3)
        assert pair is not None and set(pair) == {"a", "b"}


def test_a_pair_the_labeler_judged_is_not_offered_again_in_either_order() -> None:
    candidates = _candidates(a=0, b=0, c=1)
    judged = [frozenset(("b", "a"))]
    for seed in range(50):
        pair = next_pair(candidates, judged, random.Random(seed), target=3)
        assert pair is not None and frozenset(pair) != frozenset(("a", "b"))
        assert "c" in pair


def test_none_when_every_pair_is_judged_or_nothing_is_below_target() -> None:
    assert next_pair(_candidates(a=0, b=0), [frozenset("ab")], random.Random(0), target=3) is None
    assert next_pair(_candidates(a=3, b=4), [], random.Random(0), target=3) is None
    assert next_pair(_candidates(a=0), [], random.Random(0), target=3) is None
    assert next_pair([], [], random.Random(0), target=3) is None


def test_an_episode_at_target_may_still_be_the_partner() -> None:
    pair = next_pair(_candidates(a=0, b=3), [], random.Random(0), target=3)
    assert pair is not None and set(pair) == {"a", "b"}


def test_sides_and_ties_are_random_so_position_bias_cancels_out() -> None:
    candidates = _candidates(a=0, b=0, c=0)
    firsts = Counter()
    for seed in range(300):
        pair = next_pair(candidates, [], random.Random(seed), target=1)
        assert pair is not None and pair[0] != pair[1]
        firsts[pair[0]] += 1
    assert set(firsts) == {"a", "b", "c"} and min(firsts.values()) > 60


def test_the_same_rng_gives_the_same_pair() -> None:
    candidates = _candidates(a=0, b=1, c=0, d=2)
    assert next_pair(candidates, [], random.Random(7), target=3) == next_pair(
        candidates, [], random.Random(7), target=3
    )


def test_pair_key_is_the_same_for_both_orders() -> None:
    assert pair_key("x", "a") == pair_key("a", "x") == "a|x"
