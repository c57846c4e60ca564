"""A trained checkpoint evaluated the way the job does: loaded from its folder, executed
through its own chunk executor in the evaluator's World."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_fleet.seeds import EVALUATION_SEED_START, evaluation_seeds
from tests.workers.train.support import toy_frames
from workers.evaluate.job import _executor_for, load_policy
from workers.evaluate.rollout import rollout
from workers.runtime import JobInputError
from workers.train.configuration import PolicyConfig, TrainConfig
from workers.train.runtime import LoadedPolicy
from workers.train.trainer import train


@pytest.mark.parametrize("head", ["chunk", "flow"])
def test_a_trained_checkpoint_rolls_out_in_batches(head: str, tmp_path: Path) -> None:
    policy_config = PolicyConfig(head=head, horizon=8, n_action_steps=4, hidden_dim=32)
    result = train(
        policy_config,
        TrainConfig(steps=20, batch_size=32, warmup_steps=2, checkpoint_every=20, device="cpu"),
        toy_frames(),
        tmp_path / "run",
    )
    policy = load_policy(result.checkpoint_dir, device="cpu")
    assert isinstance(policy, LoadedPolicy)
    seeds = evaluation_seeds(EVALUATION_SEED_START, 3)
    outcomes = rollout(
        policy, "pick_place", seeds, robots=3, budget_s=1.0, executor=_executor_for(policy)
    )
    assert [o.seed for o in outcomes] == seeds
    assert all(o.duration_s >= 1.0 for o in outcomes if not o.success)
    if head == "flow":
        # Samples of a barely trained flow head disagree: the spread is reported.
        assert all(o.uncertainty_mean > 0 for o in outcomes)
    else:
        assert all(o.uncertainty_max == 0 for o in outcomes)


def test_a_folder_that_is_no_policy_fails_the_job_clearly(tmp_path: Path) -> None:
    with pytest.raises(JobInputError, match="cannot be read"):
        load_policy(tmp_path)
    (tmp_path / "config.json").write_text('{"format": "something else"}')
    with pytest.raises(JobInputError, match="cannot be loaded"):
        load_policy(tmp_path)
