"""Ratings: online updates per comparison, the Bradley–Terry re-fit and the [0, 10] scale."""

from __future__ import annotations

import random

import numpy as np
import pytest
from scipy.stats import kendalltau

from backend.rewards.ratings import (
    PRIOR,
    Comparison,
    Rating,
    RatingError,
    refit_bradley_terry,
    rescale,
    update_online,
    win_probability,
)


def _simulated(strengths: list[float], count: int, seed: int) -> list[Comparison]:
    """Comparisons of random pairs drawn from the Bradley–Terry model of ``strengths``."""
    rng = random.Random(seed)
    out = []
    for _ in range(count):
        a, b = rng.sample(range(len(strengths)), 2)
        p = 1.0 / (1.0 + np.exp(-(strengths[a] - strengths[b])))
        out.append(Comparison(f"e{a:02d}", f"e{b:02d}", "left" if rng.random() < p else "right"))
    return out


def test_a_clear_winner_rises_and_grows_surer() -> None:
    winner, loser = PRIOR, PRIOR
    for _ in range(6):
        winner, loser = update_online(winner, loser, "left")
    assert winner.mu > 1.0 > -1.0 > loser.mu
    assert winner.sigma < PRIOR.sigma and loser.sigma < PRIOR.sigma
    assert win_probability(winner, loser) > 0.8
    assert rescale(winner.mu) > 7.0 > 3.0 > rescale(loser.mu)


def test_a_right_win_is_the_mirror_of_a_left_win() -> None:
    a, b = Rating(0.3, 1.0), Rating(-0.2, 0.8)
    left_a, left_b = update_online(a, b, "left")
    right_b, right_a = update_online(b, a, "right")
    assert left_a == pytest.approx(right_a) and left_b == pytest.approx(right_b)


def test_ties_keep_means_close() -> None:
    a, b = update_online(PRIOR, PRIOR, "tie")
    assert a.mu == pytest.approx(b.mu) == pytest.approx(0.0)
    assert a.sigma < PRIOR.sigma
    strong, weak = Rating(1.5, 1.0), Rating(-1.5, 1.0)
    after_strong, after_weak = update_online(strong, weak, "tie")
    assert abs(after_strong.mu - after_weak.mu) < 3.0
    assert after_strong.mu < strong.mu and after_weak.mu > weak.mu


def test_refit_recovers_a_known_order() -> None:
    strengths = list(np.linspace(-2.0, 2.0, 20))
    fitted = refit_bradley_terry(_simulated(strengths, 2000, seed=1))
    mu = [fitted[f"e{k:02d}"].mu for k in range(20)]
    assert kendalltau(mu, strengths)[0] > 0.85
    # The Laplace errors cover the truth (centred, as the fit is) for most episodes.
    sigma = np.array([fitted[f"e{k:02d}"].sigma for k in range(20)])
    error = np.abs(np.array(mu) - (np.array(strengths) - np.mean(strengths)))
    assert np.mean(error < 2.0 * sigma) >= 0.8
    assert float(np.mean(mu)) == pytest.approx(0.0, abs=1e-6)


def test_refit_standard_errors_shrink_with_more_comparisons() -> None:
    strengths = list(np.linspace(-1.0, 1.0, 10))
    few = refit_bradley_terry(_simulated(strengths, 100, seed=2))
    many = refit_bradley_terry(_simulated(strengths, 1600, seed=2))
    assert all(many[e].sigma < 0.5 * few[e].sigma for e in few)


def test_refit_does_not_depend_on_the_order_of_comparisons() -> None:
    comparisons = _simulated(list(np.linspace(-1.0, 1.0, 8)), 300, seed=3)
    shuffled = comparisons[:]
    random.Random(0).shuffle(shuffled)
    first, second = refit_bradley_terry(comparisons), refit_bradley_terry(shuffled)
    for episode, rating in first.items():
        assert second[episode].mu == pytest.approx(rating.mu, abs=1e-4)
        assert second[episode].sigma == pytest.approx(rating.sigma, abs=1e-4)


def test_refit_counts_a_tie_as_half_a_win_each() -> None:
    tied = refit_bradley_terry([Comparison("a", "b", "tie")] * 5)
    assert tied["a"].mu == pytest.approx(tied["b"].mu, abs=1e-6)
    # One win each way is the same evidence as two ties.
    split = refit_bradley_terry([Comparison("a", "b", "left"), Comparison("a", "b", "right")])
    twice = refit_bradley_terry([Comparison("a", "b", "tie")] * 2)
    assert split["a"].sigma == pytest.approx(twice["a"].sigma, rel=1e-6)


def test_refit_rates_uncompared_episodes_at_the_prior_and_keeps_an_anchor() -> None:
    comparisons = [Comparison("a", "b", "left")] * 3 + [Comparison("b", "c", "left")] * 3
    fitted = refit_bradley_terry(comparisons, episodes=["a", "b", "c", "new"])
    assert fitted["new"].mu == pytest.approx(0.0, abs=1e-6)
    assert fitted["new"].sigma == pytest.approx(PRIOR.sigma, rel=1e-3)
    assert fitted["a"].mu > fitted["b"].mu > fitted["c"].mu
    anchored = refit_bradley_terry(comparisons, anchor={"a": 2.0, "c": 0.0})
    assert (anchored["a"].mu + anchored["c"].mu) / 2 == pytest.approx(1.0, abs=1e-6)
    assert anchored["a"].mu - anchored["b"].mu == pytest.approx(
        fitted["a"].mu - fitted["b"].mu, abs=1e-6
    )
    assert refit_bradley_terry([]) == {}


def test_online_and_refit_agree_on_the_order() -> None:
    strengths = [1.5, 0.5, -0.5, -1.5]
    comparisons = _simulated(strengths, 400, seed=4)
    online = dict.fromkeys(("e00", "e01", "e02", "e03"), PRIOR)
    for c in comparisons:
        online[c.left], online[c.right] = update_online(online[c.left], online[c.right], c.winner)
    fitted = refit_bradley_terry(comparisons)
    assert sorted(online, key=lambda e: online[e].mu) == sorted(fitted, key=lambda e: fitted[e].mu)


def test_rescale_is_a_fixed_logistic_onto_0_to_10() -> None:
    assert rescale(0.0) == pytest.approx(5.0)
    assert rescale(np.log(3.0)) == pytest.approx(7.5)  # preferred 3 times in 4
    np.testing.assert_allclose(rescale([-1e6, 1e6]), [0.0, 10.0])
    assert rescale(1.0, scale=2.0) == pytest.approx(rescale(0.5))
    values = rescale(np.linspace(-5, 5, 11))
    assert (np.diff(values) > 0).all()


def test_bad_input_says_what_is_expected() -> None:
    with pytest.raises(RatingError, match="left, right, tie; got 'draw'"):
        update_online(PRIOR, PRIOR, "draw")
    with pytest.raises(RatingError, match="with itself"):
        Comparison("a", "a", "left")
    with pytest.raises(RatingError, match="sigma must be"):
        Rating(0.0, 0.0)
    with pytest.raises(RatingError, match="not in episodes"):
        refit_bradley_terry([Comparison("a", "b", "left")], episodes=["a"])
    with pytest.raises(RatingError, match="prior_sigma"):
        refit_bradley_terry([], prior_sigma=0.0)
    with pytest.raises(RatingError, match="scale"):
        rescale(1.0, scale=-1.0)
