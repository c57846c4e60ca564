"""Episode ratings from pairwise comparisons: an online update per comparison, a batch re-fit
over all of a task's comparisons, and the fixed map onto the [0, 10] score. Pure, no I/O.

API
---
- `Rating` ``(mu, sigma)``: an episode's strength and its standard error, both in *logits*:
  under the Bradley–Terry model episode a is preferred to b with probability
  ``σ(mu_a − mu_b)``. `PRIOR` is the rating of an episode never compared.
- `Comparison` ``(left, right, winner)``: one judgment, ``winner`` "left", "right" or "tie"
  ("can't tell").
- `update_online(left, right, winner)` → the two new ratings after one comparison
  (openskill's Plackett–Luce model; a tie is a draw, which pulls the two means together).
- `refit_bradley_terry(comparisons, …)` → ``{episode_id: Rating}``: the maximum a-posteriori
  Bradley–Terry strengths under a Gaussian prior (``choix.opt_pairwise``), each with its
  Laplace standard error. Order-free: what online updates picked up from the order of the
  comparisons does not stick.
- `win_probability(a, b)`: the chance that a is preferred to b, the uncertainty included.
- `rescale(mu)` → score in [0, 10]: ``10 · σ(mu / scale)`` with a fixed scale.

One unit for both methods
-------------------------
openskill rates on its own scale (a new player at μ = 25, σ = 25/3, performance noise
β = 25/6), where two players' outcome has logit ``(μ_a − μ_b) / √(σ_a² + σ_b² + 2β²)``.
Dividing by ``√2·β`` (`OPENSKILL_UNIT`) and moving 25 to 0 turns that into logits, so an
online rating and a re-fit rating of the same episode are comparable numbers and either can
be stored, ranked, paired on and rescaled. The prior then is ``mu = 0``, ``sigma = √2``;
the re-fit uses the same prior, so the two agree where the data are the same.

Why a fixed logistic, not min-max
---------------------------------
``rescale`` depends on the episode's own strength only: ``mu = 0`` (a typical episode of
the task: the prior mean, and the mean of the re-fit strengths) scores 5, and
``10 · σ(mu)`` is ten times the chance that the episode is preferred to that typical one.
Adding episodes changes an existing episode's score only through evidence about it (its
comparisons, and the mean strength moving by a new episode's strength ÷ the number of
episodes); `refit_bradley_terry`'s ``anchor`` removes even that drift. Min-max over the
current set would instead move every score whenever a new best or worst episode arrives,
and would stretch a task whose episodes are all alike over the whole [0, 10].
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import choix
import numpy as np
from choix.utils import inv_posdef
from numpy.typing import ArrayLike, NDArray
from openskill.models import PlackettLuce

__all__ = [
    "OPENSKILL_UNIT",
    "PRIOR",
    "PRIOR_SIGMA",
    "WINNERS",
    "Comparison",
    "Rating",
    "RatingError",
    "Winner",
    "as_winner",
    "refit_bradley_terry",
    "rescale",
    "update_online",
    "win_probability",
]

Winner = Literal["left", "right", "tie"]
WINNERS: tuple[Winner, ...] = ("left", "right", "tie")

# openskill's defaults, named: a new player's mean and spread, and the performance noise.
_OS_MU = 25.0
_OS_SIGMA = 25.0 / 3.0
_OS_BETA = 25.0 / 6.0
# One logit in openskill's units (see the module docstring).
OPENSKILL_UNIT = math.sqrt(2.0) * _OS_BETA
# The prior spread of a strength in logits (√2: openskill's 25/3 over its unit).
PRIOR_SIGMA = _OS_SIGMA / OPENSKILL_UNIT
MAX_SCORE = 10.0
# An episode's quality does not change over time, so the rating has no dynamics term
# (openskill's tau would let sigma grow back between comparisons, as for a player).
_MODEL = PlackettLuce(mu=_OS_MU, sigma=_OS_SIGMA, beta=_OS_BETA, tau=0.0)
# Above this many episodes the Laplace covariance is not inverted in full (O(n³)): the
# standard error is then the inverse square root of the Hessian's diagonal (a lower bound).
FULL_COVARIANCE_UP_TO = 3000


class RatingError(ValueError):
    """Bad input to a rating function; the message says what was expected."""


@dataclass(frozen=True, slots=True)
class Rating:
    """An episode's strength ``mu`` and its standard error ``sigma``, in logits (> 0)."""

    mu: float
    sigma: float

    def __post_init__(self) -> None:
        if not math.isfinite(self.mu):
            raise RatingError(f"mu must be a finite number of logits, got {self.mu}")
        if not (math.isfinite(self.sigma) and self.sigma > 0):
            raise RatingError(f"sigma must be a finite number of logits > 0, got {self.sigma}")


PRIOR = Rating(0.0, PRIOR_SIGMA)


@dataclass(frozen=True, slots=True)
class Comparison:
    """One judgment of the pair (left, right): ``winner`` "left", "right" or "tie"."""

    left: str
    right: str
    winner: Winner

    def __post_init__(self) -> None:
        if self.winner not in WINNERS:
            raise RatingError(f"winner must be one of {', '.join(WINNERS)}; got {self.winner!r}")
        if self.left == self.right:
            raise RatingError(f"an episode cannot be compared with itself ({self.left!r})")


def as_winner(value: str) -> Winner:
    """``value`` as a `Winner` (e.g. read back from storage).

    Raises:
        RatingError: anything but "left", "right" or "tie".
    """
    for winner in WINNERS:
        if value == winner:
            return winner
    raise RatingError(f"winner must be one of {', '.join(WINNERS)}; got {value!r}")


def _to_openskill(rating: Rating) -> tuple[float, float]:
    return _OS_MU + rating.mu * OPENSKILL_UNIT, rating.sigma * OPENSKILL_UNIT


def update_online(left: Rating, right: Rating, winner: Winner) -> tuple[Rating, Rating]:
    """The ratings of the two episodes after one comparison (openskill Plackett–Luce).

    Args:
        left, right: their ratings before it (`PRIOR` for an episode never compared).
        winner: "left", "right" or "tie" (a draw: the means move towards each other and
            both sigmas shrink).

    Returns:
        (left, right) after the comparison, in logits.

    Raises:
        RatingError: an unknown ``winner``.
    """
    if winner not in WINNERS:
        raise RatingError(f"winner must be one of {', '.join(WINNERS)}; got {winner!r}")
    a = _MODEL.rating(*_to_openskill(left))
    b = _MODEL.rating(*_to_openskill(right))
    ranks = {"left": [0.0, 1.0], "right": [1.0, 0.0], "tie": [0.0, 0.0]}[winner]
    [[a2], [b2]] = _MODEL.rate([[a], [b]], ranks=ranks)
    return (
        Rating((a2.mu - _OS_MU) / OPENSKILL_UNIT, a2.sigma / OPENSKILL_UNIT),
        Rating((b2.mu - _OS_MU) / OPENSKILL_UNIT, b2.sigma / OPENSKILL_UNIT),
    )


def win_probability(a: Rating, b: Rating) -> float:
    """The chance that a is preferred to b: ``σ((mu_a − mu_b) / √(1 + π/8 · (σ_a² + σ_b²)))``,
    the Bradley–Terry probability averaged over both ratings' uncertainty (probit
    approximation)."""
    spread = math.sqrt(1.0 + math.pi / 8.0 * (a.sigma**2 + b.sigma**2))
    return 1.0 / (1.0 + math.exp(-(a.mu - b.mu) / spread))


def _indexed(
    comparisons: Sequence[Comparison],
) -> tuple[list[str], NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """The compared episodes (sorted) and, per comparison, (left index, right index, left's
    score: 1 won, 0 lost, ½ tie)."""
    ids = sorted({e for c in comparisons for e in (c.left, c.right)})
    index = {e: k for k, e in enumerate(ids)}
    left = np.array([index[c.left] for c in comparisons], dtype=np.int64)
    right = np.array([index[c.right] for c in comparisons], dtype=np.int64)
    score = np.array([{"left": 1.0, "right": 0.0, "tie": 0.5}[c.winner] for c in comparisons])
    return ids, left, right, score


def _laplace_sigma(
    theta: NDArray[np.float64],
    left: NDArray[np.int64],
    right: NDArray[np.int64],
    prior_sigma: float,
) -> NDArray[np.float64]:
    """Standard errors (n,) of the strengths relative to their mean, from the Hessian of the
    negative log-posterior at ``theta``."""
    n = theta.shape[0]
    p = 1.0 / (1.0 + np.exp(-(theta[left] - theta[right])))
    curvature = p * (1.0 - p)  # a tie has the same curvature as a decided comparison
    diagonal = np.full(n, 1.0 / prior_sigma**2)
    np.add.at(diagonal, left, curvature)
    np.add.at(diagonal, right, curvature)
    if n > FULL_COVARIANCE_UP_TO:
        return np.asarray(1.0 / np.sqrt(diagonal))
    hessian = np.diag(diagonal)
    np.add.at(hessian, (left, right), -curvature)
    np.add.at(hessian, (right, left), -curvature)
    covariance = inv_posdef(hessian)
    # The error of each strength relative to the mean (the scale's zero): comparisons say
    # nothing about a common shift, whose prior spread would otherwise add σ0²/n to all.
    row_means = covariance.mean(axis=1)
    centred = np.diag(covariance) - 2.0 * row_means + row_means.mean()
    return np.asarray(np.sqrt(np.clip(centred, 1e-12, None)))


def refit_bradley_terry(
    comparisons: Sequence[Comparison],
    *,
    episodes: Iterable[str] | None = None,
    prior_sigma: float = PRIOR_SIGMA,
    anchor: Mapping[str, float] | None = None,
    initial: Mapping[str, float] | None = None,
) -> dict[str, Rating]:
    """Bradley–Terry strengths of every episode from all of its task's comparisons.

    The maximum a-posteriori estimate under independent ``N(0, prior_sigma²)`` priors,
    found by ``choix.opt_pairwise`` (Newton-CG). A tie counts as half a win for each side:
    choix takes unweighted (winner, loser) pairs, so every decided comparison is given
    twice and a tie once in each direction, with the penalty doubled to match
    (``alpha = 1 / prior_sigma²`` on choix's ``alpha · Σθ²``). ``sigma`` is the Laplace
    standard error: the square root of the diagonal of the inverse Hessian of the negative
    log-posterior at the estimate (full inverse up to `FULL_COVARIANCE_UP_TO` episodes), for
    the strength relative to the mean of all (the scale's zero).
    Cost: O(comparisons) Python per Newton step, O(n³) for the covariance.

    Args:
        comparisons: every current comparison of the task, any order (the result does not
            depend on it).
        episodes: the episodes to rate (default: those the comparisons name); one with no
            comparison gets the prior ``Rating(0, prior_sigma)``.
        prior_sigma: the prior spread of a strength in logits (> 0; default openskill's).
        anchor: previous strengths of some episodes; the result is shifted so these keep
            their mean, which pins the zero point of the scale across re-fits (the
            likelihood does not depend on a common shift; the estimate's mean is 0).
        initial: a starting point (e.g. the last re-fit) that saves Newton steps; episodes
            missing from it start at 0. It does not change the result.

    Returns:
        ``{episode_id: Rating}`` for every rated episode.

    Raises:
        RatingError: ``prior_sigma`` not > 0, or comparisons naming an episode that
            ``episodes`` leaves out.
    """
    if not (math.isfinite(prior_sigma) and prior_sigma > 0):
        raise RatingError(f"prior_sigma must be a finite number of logits > 0, got {prior_sigma}")
    ids, left, right, score = _indexed(comparisons)
    # An episode never compared keeps its prior: its strength is 0 in the MAP and it does
    # not touch the others, so it is left out of the fit.
    unrated: dict[str, Rating] = {}
    if episodes is not None:
        unrated = {e: Rating(0.0, prior_sigma) for e in episodes}
        missing = sorted(set(ids) - unrated.keys())
        if missing:
            raise RatingError(f"comparisons name episodes not in episodes, e.g. {missing[:5]}")
    n = len(ids)
    if n == 0:
        return unrated
    data: list[tuple[int, int]] = []
    for a, b, s in zip(left.tolist(), right.tolist(), score.tolist(), strict=True):
        if s == 1.0:
            data += [(a, b), (a, b)]
        elif s == 0.0:
            data += [(b, a), (b, a)]
        else:
            data += [(a, b), (b, a)]
    start = np.zeros(n)
    if initial:
        start = np.array([float(initial.get(e, 0.0)) for e in ids])
        start -= start.mean()
    theta = np.asarray(
        choix.opt_pairwise(
            n, data, alpha=1.0 / prior_sigma**2, method="Newton-CG", initial_params=start
        ),
        dtype=np.float64,
    )
    if anchor:
        shared = [k for k, e in enumerate(ids) if e in anchor]
        if shared:
            previous = np.array([float(anchor[ids[k]]) for k in shared])
            theta = theta + float(np.mean(previous - theta[shared]))
    sigma = _laplace_sigma(theta, left, right, prior_sigma)
    return unrated | {e: Rating(float(theta[k]), float(sigma[k])) for k, e in enumerate(ids)}


def rescale(mu: ArrayLike, *, scale: float = 1.0) -> NDArray[np.float64]:
    """Scores in [0, 10] from strengths in logits: ``10 · σ(mu / scale)``.

    With the default ``scale`` 1 a score is ten times the chance of being preferred to a
    typical episode (strength 0); a larger ``scale`` spreads strong tasks less towards the
    ends. Fixed, so a score does not change when other episodes are added (module
    docstring). Shape in = shape out (a 0-d array for a number).

    Raises:
        RatingError: ``scale`` not > 0, or a strength that is not finite.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise RatingError(f"scale must be a finite number of logits > 0, got {scale}")
    values = np.asarray(mu, dtype=np.float64)
    if not np.isfinite(values).all():
        raise RatingError("strengths must be finite numbers of logits")
    # σ(x) = (1 + tanh(x/2)) / 2 does not overflow for large |x|.
    return np.asarray(MAX_SCORE * 0.5 * (1.0 + np.tanh(values / (2.0 * scale))))
