"""``dfactory bench ranking``: how many comparisons random and active pairing need to rank
episodes, with simulated labelers. A pure simulation: no stack, no database, no HTTP; it
measures the algorithms (pairing, online ratings, the Bradley–Terry re-fit) only.

For each seed:

1. ``episodes`` episodes get a hidden ground-truth quality in [0, 10]: ``uniform`` draws
   them evenly over [0, 10]; ``recorded`` draws from the qualities
   (``backend.labeling.ground_truth``) of 120 demonstrations recorded by the bot tutors
   (``bots.demonstrations``, 40 per task, seeds 0 and 1), smoothed by a Gaussian of
   0.15 so that no two are exactly equal.
2. ``labelers`` bot labelers (``bots.labeler_noise.sample_noise``: bias, noise,
   careless rate, Bradley–Terry temperature, "can't tell" margin) take turns; the same
   labelers, in the same turns, serve both pairings.
3. Each turn the pairing (``backend.labeling.pairing.next_pair`` or
   ``backend.rewards.active_pairing.next_pair_active``; no target, coverage 1) picks a
   pair for that labeler among all episodes, the labeler answers
   (``comparison_winner``), and the two online ratings are updated
   (``ratings.update_online``; active pairing reads them).
4. Kendall's τ (τ-b) against the ground truth is taken for the re-fit
   (``ratings.refit_bradley_terry`` over the comparisons so far) at the budgets, then
   every ×1.25 up to ``max_comparisons``; ``labels_to_tau90_*`` is the fewest comparisons
   after which it reaches ``tau_target``, the crossing narrowed by bisection to 2 %. A run
   stops once it has reached the target and passed the last budget. The online ratings'
   τ is taken every 100 comparisons (``labels_to_tau90_online_*``).

The result averages over seeds (a ``labels_to_tau90_*`` is null when a seed did not reach
the target within ``max_comparisons``) and adds the time per pairing call (measured in the runs,
and separately with 500 candidates as the queue gives) and ``machine_probe_us``.
"""

from __future__ import annotations

import random
import statistics
import time
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from scipy.stats import kendalltau

from backend.labeling.pairing import PairCandidate, next_pair
from backend.rewards.active_pairing import next_pair_active
from backend.rewards.ratings import (
    PRIOR,
    Comparison,
    Rating,
    as_winner,
    refit_bradley_terry,
    update_online,
)
from bots.labeler_noise import LabelerNoise, careless, comparison_winner, sample_noise

Strategy = Literal["random", "active"]
STRATEGIES: tuple[Strategy, ...] = ("random", "active")
QUALITY_DISTRIBUTIONS = ("uniform", "recorded")
DEFAULT_BUDGETS = (200, 400, 800, 1600, 3200, 6400, 12800)
# Ground-truth qualities of 120 bot demonstrations (pick_place, handover, pack_items).
RECORDED_QUALITIES = (
    1.21, 1.21, 2.36, 3.02, 3.18, 5.23, 5.24, 6.02, 6.04, 6.06, 6.30, 6.61, 6.83, 6.85, 6.92,
    7.29, 7.38, 7.38, 7.46, 7.49, 7.63, 7.63, 7.66, 7.70, 7.70, 7.70, 7.72, 7.78, 7.83, 7.86,
    7.94, 7.99, 7.99, 8.07, 8.11, 8.15, 8.19, 8.23, 8.24, 8.30, 8.33, 8.36, 8.38, 8.39, 8.42,
    8.44, 8.46, 8.49, 8.58, 8.60, 8.64, 8.65, 8.66, 8.66, 8.68, 8.68, 8.69, 8.69, 8.70, 8.75,
    8.79, 8.82, 8.85, 8.85, 8.88, 8.89, 8.91, 8.95, 8.97, 8.97, 8.99, 9.03, 9.04, 9.04, 9.12,
    9.14, 9.16, 9.17, 9.19, 9.22, 9.22, 9.23, 9.27, 9.28, 9.28, 9.29, 9.29, 9.30, 9.31, 9.31,
    9.31, 9.32, 9.34, 9.35, 9.37, 9.38, 9.41, 9.42, 9.42, 9.43, 9.44, 9.44, 9.45, 9.46, 9.47,
    9.49, 9.51, 9.53, 9.55, 9.55, 9.56, 9.56, 9.58, 9.60, 9.61, 9.61, 9.62, 9.65, 9.67, 9.71,
)  # fmt: skip
RECORDED_SMOOTHING = 0.15
ONLINE_EVERY = 100
SEARCH_RESOLUTION = 0.02
TIMING_CANDIDATES = 500
TIMING_CALLS = 200


def draw_qualities(count: int, distribution: str, rng: np.random.Generator) -> np.ndarray:
    """``count`` ground-truth qualities in [0, 10] (module docstring), shape (count,).

    Raises:
        ValueError: an unknown distribution.
    """
    if distribution == "uniform":
        return rng.uniform(0.0, 10.0, count)
    if distribution == "recorded":
        base = rng.choice(np.array(RECORDED_QUALITIES), count)
        return np.clip(base + rng.normal(0.0, RECORDED_SMOOTHING, count), 0.0, 10.0)
    raise ValueError(f"qualities must be one of {', '.join(QUALITY_DISTRIBUTIONS)}")


def kendall_tau(estimate: Sequence[float], truth: np.ndarray) -> float:
    """Kendall's τ-b between an estimated and the true order."""
    return float(kendalltau(np.asarray(estimate), truth)[0])


class Simulation:
    """One strategy on one seed, advanced turn by turn: the labelers in turn, pairs chosen
    by ``strategy``, online ratings updated; the comparisons are kept in order."""

    def __init__(
        self,
        strategy: Strategy,
        truth: np.ndarray,
        labelers: Sequence[LabelerNoise],
        seed: int,
        limit: int,
    ) -> None:
        self.strategy = strategy
        self.truth = truth
        self.labelers = labelers
        self.limit = limit
        self.ids = [f"e{k:04d}" for k in range(truth.shape[0])]
        self._index = {e: k for k, e in enumerate(self.ids)}
        self._counts = dict.fromkeys(self.ids, 0)
        self.ratings: dict[str, Rating] = dict.fromkeys(self.ids, PRIOR)
        self._judged: list[set[frozenset[str]]] = [set() for _ in labelers]
        self._pick_rng = random.Random(seed)
        self._answer_rng = np.random.default_rng([seed, 0xA5])
        self.log: list[Comparison] = []
        self.online_tau: dict[int, float] = {}
        self.pick_s: list[float] = []
        self.exhausted = False

    def advance(self, comparisons: int) -> None:
        """Go on until ``comparisons`` comparisons are made (or no pair is left)."""
        while len(self.log) < comparisons and not self.exhausted:
            self._turn()

    def _turn(self) -> None:
        who = len(self.log) % len(self.labelers)
        candidates = [PairCandidate(e, self._counts[e]) for e in self.ids]
        started = time.perf_counter()
        # No target: the queue's stopping rule is not what is measured here.
        if self.strategy == "active":
            pair = next_pair_active(
                candidates, self.ratings, self._judged[who], self._pick_rng, target=self.limit
            )
        else:
            pair = next_pair(candidates, self._judged[who], self._pick_rng, target=self.limit)
        self.pick_s.append(time.perf_counter() - started)
        if pair is None:
            self.exhausted = True
            return
        left, right = pair
        noise = self.labelers[who]
        rng = self._answer_rng
        winner = as_winner(
            comparison_winner(
                float(self.truth[self._index[left]]),
                float(self.truth[self._index[right]]),
                noise,
                rng,
                lazy=careless(noise, rng),
            )
        )
        ratings = self.ratings
        ratings[left], ratings[right] = update_online(ratings[left], ratings[right], winner)
        self._judged[who].add(frozenset(pair))
        self._counts[left] += 1
        self._counts[right] += 1
        self.log.append(Comparison(left, right, winner))
        if len(self.log) % ONLINE_EVERY == 0:
            mu = [ratings[e].mu for e in self.ids]
            self.online_tau[len(self.log)] = kendall_tau(mu, self.truth)


class RefitCurve:
    """Kendall's τ of the re-fit after the first m comparisons of a simulation, memoized."""

    def __init__(self, simulation: Simulation) -> None:
        self._sim = simulation
        self._taus: dict[int, float] = {}
        self._last: dict[str, Rating] = {}
        self.refit_s: list[float] = []

    def tau(self, m: int) -> float:
        if m not in self._taus:
            sim = self._sim
            started = time.perf_counter()
            fitted = refit_bradley_terry(
                sim.log[:m], episodes=sim.ids, initial={e: r.mu for e, r in self._last.items()}
            )
            self.refit_s.append(time.perf_counter() - started)
            self._last = fitted
            self._taus[m] = kendall_tau([fitted[e].mu for e in sim.ids], sim.truth)
        return self._taus[m]


def checkpoints(budgets: Sequence[int], limit: int) -> list[int]:
    """The budgets, then ×1.25 steps up to ``limit`` (where τ is looked at for the target)."""
    points = [b for b in budgets if b < limit]
    m = points[-1] if points else 100
    while m < limit:
        m = min(limit, max(m + 1, int(m * 1.25)))
        points.append(m)
    return sorted(set(points))


def measure(simulation: Simulation, budgets: Sequence[int], target: float) -> dict[str, Any]:
    """Advance through the checkpoints until τ of the re-fit has reached ``target`` and the
    budgets are done; the first crossing is narrowed by bisection to ``SEARCH_RESOLUTION``
    (τ taken as rising between two checkpoints)."""
    curve = RefitCurve(simulation)
    reached: int | None = None
    low = 0
    last_budget = max(budgets, default=0)
    for point in checkpoints(budgets, simulation.limit):
        if reached is not None and point > last_budget:
            break
        simulation.advance(point)
        if len(simulation.log) < point:
            break
        if reached is None:
            if curve.tau(point) >= target:
                high = point
                while high - low > max(SEARCH_RESOLUTION * high, 1.0):
                    middle = (low + high) // 2
                    if curve.tau(middle) >= target:
                        high = middle
                    else:
                        low = middle
                reached = high
            else:
                low = point
    done = len(simulation.log)
    online = simulation.online_tau
    return {
        "labels_to_tau90": reached,
        "labels_to_tau90_online": next((m for m, t in sorted(online.items()) if t >= target), None),
        "comparisons_made": done,
        "tau_at": {str(b): round(curve.tau(b), 4) for b in budgets if b <= done},
        "tau_online_at": {str(b): round(online[b], 4) for b in budgets if b in online},
        "refits": len(curve.refit_s),
        "refit_s": curve.refit_s,
    }


def _ms(values: Sequence[float]) -> dict[str, float]:
    ordered = sorted(values)
    return {
        "mean": round(1000.0 * statistics.fmean(ordered), 3),
        "p50": round(1000.0 * ordered[len(ordered) // 2], 3),
        "p99": round(1000.0 * ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))], 3),
    }


def time_pairing(candidates: int = TIMING_CANDIDATES, calls: int = TIMING_CALLS) -> dict[str, Any]:
    """ms per call of each pairing with ``candidates`` candidates, ratings spread as after
    a few comparisons each, and a labeler who judged 1000 pairs."""
    rng = np.random.default_rng(0)
    ids = [f"e{k:04d}" for k in range(candidates)]
    pool = [
        PairCandidate(e, int(c)) for e, c in zip(ids, rng.integers(0, 10, candidates), strict=True)
    ]
    mu, sigma = rng.normal(0.0, 1.5, candidates), rng.uniform(0.3, 1.4, candidates)
    ratings = {e: Rating(float(m), float(s)) for e, m, s in zip(ids, mu, sigma, strict=True)}
    judged = {frozenset(rng.choice(ids, 2, replace=False).tolist()) for _ in range(1000)}
    pick = random.Random(0)
    out: dict[str, Any] = {"candidates": candidates, "judged_pairs": len(judged)}
    for strategy in STRATEGIES:
        spent = []
        for _ in range(calls):
            started = time.perf_counter()
            if strategy == "active":
                next_pair_active(pool, ratings, judged, pick, target=10)
            else:
                next_pair(pool, judged, pick, target=10)
            spent.append(time.perf_counter() - started)
        out[strategy] = _ms(spent)
    return out


def _mean(values: Sequence[float | None]) -> float | None:
    """The mean over seeds, None when a seed has no value (did not reach the target)."""
    known = [v for v in values if v is not None]
    return round(statistics.fmean(known), 1) if known and len(known) == len(values) else None


def run_ranking_benchmark(
    episodes: int = 200,
    *,
    seeds: int = 3,
    labelers: int = 20,
    qualities: str = "uniform",
    budgets: Sequence[int] = DEFAULT_BUDGETS,
    tau_target: float = 0.9,
    max_comparisons: int | None = None,
    first_seed: int = 0,
) -> dict[str, Any]:
    """Run the benchmark and return its result object (module docstring).

    Args:
        episodes: episodes to rank (≥ 2).
        seeds: independent runs averaged (episodes, labelers and answers differ per seed).
        labelers: bot labelers taking turns (≥ 1).
        qualities: "uniform" or "recorded" (module docstring).
        budgets: comparison counts at which τ is reported.
        tau_target: the τ that ``labels_to_tau90_*`` waits for.
        max_comparisons: the most comparisons a run makes (default 100 per episode).
        first_seed: the first seed.

    Raises:
        ValueError: an argument outside what is described here.
    """
    from sim_fleet.bench import machine_probe_us

    if episodes < 2 or seeds < 1 or labelers < 1:
        raise ValueError("expected episodes ≥ 2, seeds ≥ 1 and labelers ≥ 1")
    if qualities not in QUALITY_DISTRIBUTIONS:
        raise ValueError(f"qualities must be one of {', '.join(QUALITY_DISTRIBUTIONS)}")
    limit = max_comparisons or 100 * episodes
    budgets = sorted(b for b in budgets if 0 < b <= limit)
    probe_before = machine_probe_us()
    started = time.perf_counter()
    per_seed: list[dict[str, Any]] = []
    picks: dict[str, list[float]] = {s: [] for s in STRATEGIES}
    refits: list[float] = []
    for seed in range(first_seed, first_seed + seeds):
        truth = draw_qualities(episodes, qualities, np.random.default_rng([seed, 0x9A]))
        noises = [sample_noise(seed * 1000 + k) for k in range(labelers)]
        row: dict[str, Any] = {"seed": seed}
        for strategy in STRATEGIES:
            simulation = Simulation(strategy, truth, noises, seed, limit)
            measured = measure(simulation, budgets, tau_target)
            refits += measured.pop("refit_s")
            picks[strategy] += simulation.pick_s
            row[strategy] = measured
        per_seed.append(row)

    def mean_of(strategy: str, key: str) -> float | None:
        return _mean([r[strategy][key] for r in per_seed])

    def tau_table(strategy: str, key: str) -> dict[str, float]:
        return {
            str(b): round(statistics.fmean(r[strategy][key][str(b)] for r in per_seed), 4)
            for b in budgets
            if all(str(b) in r[strategy][key] for r in per_seed)
        }

    random_n = mean_of("random", "labels_to_tau90")
    active_n = mean_of("active", "labels_to_tau90")
    ratio = round(active_n / random_n, 3) if random_n and active_n else None
    return {
        "simulation": "pure: bot labeler noise model, no stack",
        "episodes": episodes,
        "seeds": seeds,
        "labelers": labelers,
        "qualities": qualities,
        "tau_target": tau_target,
        "max_comparisons": limit,
        "labels_to_tau90_random": random_n,
        "labels_to_tau90_active": active_n,
        "ratio": ratio,
        "fewer_comparisons_pct": None if ratio is None else round(100.0 * (1.0 - ratio), 1),
        "labels_to_tau90_online_random": mean_of("random", "labels_to_tau90_online"),
        "labels_to_tau90_online_active": mean_of("active", "labels_to_tau90_online"),
        "tau_at_budget": {s: tau_table(s, "tau_at") for s in STRATEGIES},
        "tau_online_at_budget": {s: tau_table(s, "tau_online_at") for s in STRATEGIES},
        "next_pair_ms": {s: _ms(picks[s]) for s in STRATEGIES},
        "next_pair_ms_at_500": time_pairing(),
        "refit_s": {"count": len(refits), "mean": round(statistics.fmean(refits), 3)}
        if refits
        else None,
        "per_seed": per_seed,
        "wall_s": round(time.perf_counter() - started, 1),
        "machine_probe_us": [probe_before, machine_probe_us()],
    }
