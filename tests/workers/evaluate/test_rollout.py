"""Rollouts in the evaluator's own World: the scripted expert and a random policy, through
the same chunk interface a trained policy uses, must come out far apart."""

from __future__ import annotations

import pytest

from sim_fleet.seeds import EVALUATION_SEED_START, evaluation_seeds, is_training_seed
from sim_fleet.tasks import get_task
from workers.evaluate.baselines import ExpertPolicy, RandomPolicy
from workers.evaluate.rollout import EpisodeOutcome, rollout
from workers.evaluate.stats import summarize

SEEDS = evaluation_seeds(EVALUATION_SEED_START, 10)
# Long enough for the expert (about 8 s per pick), short enough to keep the test fast.
BUDGET_S = 12.0


@pytest.fixture(scope="module")
def expert_outcomes() -> list[EpisodeOutcome]:
    return rollout(ExpertPolicy(), "pick_place", SEEDS, robots=5, budget_s=BUDGET_S)


def test_the_scripted_expert_succeeds_on_held_out_seeds(
    expert_outcomes: list[EpisodeOutcome],
) -> None:
    assert [o.seed for o in expert_outcomes] == SEEDS
    assert not any(is_training_seed(seed) for seed in SEEDS)
    summary = summarize(get_task("pick_place"), expert_outcomes)
    assert summary["successes"] >= 9
    assert summary["ci_low"] > 0.5
    assert summary["subtask_rates"]["grasp_object"] >= 0.9
    assert 3.0 < summary["median_success_s"] < BUDGET_S
    for outcome in expert_outcomes:
        if outcome.success:
            assert outcome.subtasks == ["grasp_object", "lift_object", "place_in_tote"]
            assert outcome.time_s == outcome.duration_s


def test_a_random_policy_almost_never_succeeds() -> None:
    outcomes = rollout(RandomPolicy(seed=3), "pick_place", SEEDS, robots=10, budget_s=BUDGET_S)
    summary = summarize(get_task("pick_place"), outcomes)
    assert summary["successes"] <= 1
    assert summary["ci_high"] < 0.5
    assert summary["median_success_s"] is None or summary["successes"] == 1
    assert all(o.reason in ("time budget", "success") for o in outcomes)
    assert all(o.duration_s >= BUDGET_S for o in outcomes if not o.success)


def test_episodes_are_reproducible_per_seed(expert_outcomes: list[EpisodeOutcome]) -> None:
    # The same seeds in waves of another size give the same episodes.
    again = rollout(ExpertPolicy(), "pick_place", SEEDS[:3], robots=3, budget_s=BUDGET_S)
    assert [o.as_row() for o in again] == [o.as_row() for o in expert_outcomes[:3]]


def test_held_out_seed_ranges_are_checked() -> None:
    with pytest.raises(ValueError, match="leave the held-out range"):
        evaluation_seeds(1000, 10)
    with pytest.raises(ValueError, match="give at least one seed"):
        rollout(RandomPolicy(), "pick_place", [])
