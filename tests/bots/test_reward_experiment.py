"""The reward experiment end to end at its smallest: bot demonstrations of mixed quality
registered by a private stack, labeled by a bot labeler over HTTP, rewarded and built into
a dataset by the stack's worker, then an advantage-weighted policy trained and evaluated."""

from __future__ import annotations

from pathlib import Path

from bots.reward_experiment import RewardExperimentSettings, run_reward_experiment


def test_labels_become_rewards_that_weight_the_training_frames(tmp_path: Path) -> None:
    settings = RewardExperimentSettings(
        episodes=4, labelers=1, steps=5, eval_episodes=1, eval_robots=1, arms=("awbc",)
    )
    summary = run_reward_experiment(tmp_path, settings)
    assert summary["episodes"] == 4 and summary["clumsy_episodes"] == 2
    assert summary["labeler_errors"] == 0 and summary["labels"] > 0
    assert summary["rewards"]["episodes_with_R"] == 4
    (arm,) = summary["arms"]
    assert arm["objective"] == "awbc" and arm["episodes"] == summary["successes"]
    # Advantage weights are not all equal: the frames are worth fewer equally weighted ones.
    assert 0 < arm["effective_frames"] < arm["frames"]
    assert 0.0 <= arm["success_rate"] <= 1.0
