"""The training loop: fitting, determinism, resume after an interruption, cancel."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.workers.train.conftest import FIT, TINY_CHUNK, TINY_FLOW
from tests.workers.train.support import toy_frames
from workers.datasets.training_view import TrainingFrames
from workers.train.checkpoint import read_policy
from workers.train.configuration import ConfigError, TrainConfig
from workers.train.modeling import build_model
from workers.train.objectives import ObjectiveError
from workers.train.trainer import (
    TrainingCancelled,
    TrainProgress,
    TrainResult,
    make_batch,
    prepare_data,
    train,
)

SHORT = replace(FIT, steps=24, batch_size=32, checkpoint_every=8, val_fraction=0.34)
CPU = torch.device("cpu")


def _chunk_error(run: TrainResult, frames: TrainingFrames) -> tuple[float, float]:
    """Mean |chunk - data| on the training frames before (fresh init) and after training."""
    pc = TINY_CHUNK if run.checkpoint_dir.parent.name.startswith("chunk") else TINY_FLOW
    data = prepare_data(pc, FIT, frames, CPU)
    batch = make_batch(data, np.arange(0, frames.frame_count, 3), pc.horizon)
    torch.manual_seed(0)
    fresh = build_model(pc, data.layout.obs_dim, 20).eval()
    trained = build_model(pc, data.layout.obs_dim, 20).eval()
    trained.load_state_dict(read_policy(run.checkpoint_dir, CPU)[0])
    valid = ~batch["action_is_pad"]
    errors = []
    for model in (fresh, trained):
        chunk, _ = model.predict(batch["obs"])  # type: ignore[operator]
        errors.append(float((chunk - batch["action"]).abs()[valid].mean()))
    return errors[0], errors[1]


@pytest.mark.parametrize("head", ["chunk", "flow"])
def test_each_head_fits_a_small_dataset(
    head: str, request: pytest.FixtureRequest, toy: TrainingFrames
) -> None:
    run: TrainResult = request.getfixturevalue(f"{head}_run")
    before, after = _chunk_error(run, toy)
    assert after < before / 10, (before, after)
    if head == "chunk":
        assert run.history[-1]["train_loss"] < run.history[0]["train_loss"] / 10
    assert run.steps_done == run.metrics["steps"]


def test_same_seed_same_losses_and_progress_per_epoch(tmp_path: Path, toy: TrainingFrames) -> None:
    seen: list[TrainProgress] = []
    a = train(TINY_FLOW, SHORT, toy, tmp_path / "a", progress=seen.append)
    b = train(TINY_FLOW, SHORT, toy, tmp_path / "b")
    assert _losses(a) == _losses(b)
    # 4 of 6 episodes train: 120 frames, 3 batches of 32 per epoch, 24 steps = 8 epochs.
    assert [p.epoch for p in seen] == list(range(1, 9))
    assert [p.step for p in seen] == list(range(3, 25, 3))
    assert all(p.val_loss is not None for p in seen)
    assert a.metrics["val_episodes"] == 2 and a.metrics["train_episodes"] == 4
    other = train(TINY_FLOW, replace(SHORT, seed=1), toy, tmp_path / "c")
    assert other.history[-1]["train_loss"] != a.history[-1]["train_loss"]


def _losses(run: TrainResult) -> list[tuple[int, float, float | None]]:
    """(step, train loss, validation loss) per epoch: what must not depend on timing."""
    return [(h["step"], h["train_loss"], h["val_loss"]) for h in run.history]


def _weights(run: TrainResult) -> dict[str, torch.Tensor]:
    return read_policy(run.checkpoint_dir, CPU)[0]


def test_an_interrupted_run_resumes_to_the_same_weights(
    tmp_path: Path, toy: TrainingFrames
) -> None:
    whole = train(TINY_FLOW, SHORT, toy, tmp_path / "whole")
    asked = 0

    def stop_after_13() -> bool:
        nonlocal asked
        asked += 1
        return asked > 13

    with pytest.raises(TrainingCancelled) as caught:
        train(TINY_FLOW, SHORT, toy, tmp_path / "cut", should_stop=stop_after_13)
    assert caught.value.step == 13
    assert not (tmp_path / "cut" / "policy").exists()
    resumed = train(TINY_FLOW, SHORT, toy, tmp_path / "cut")
    assert resumed.resumed_from_step == 8  # the last checkpoint before the stop
    assert resumed.steps_done == 24
    assert _losses(resumed) == _losses(whole)
    for name, value in _weights(whole).items():
        assert torch.equal(value, _weights(resumed)[name]), name


def test_resume_false_starts_over_and_other_configs_are_refused(
    tmp_path: Path, toy: TrainingFrames
) -> None:
    train(TINY_CHUNK, SHORT, toy, tmp_path)
    again = train(TINY_CHUNK, SHORT, toy, tmp_path, resume=False)
    assert again.resumed_from_step is None
    from workers.train.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="other configs"):
        train(TINY_CHUNK, replace(SHORT, lr=1e-4), toy, tmp_path)


def test_objectives_weight_or_drop_frames(tmp_path: Path) -> None:
    frames = toy_frames(with_rewards=True)
    config = replace(SHORT, steps=3, val_fraction=0.0)
    kept = train(
        TINY_CHUNK,
        replace(config, objective="filter", filter_min_return=3.0),
        frames,
        tmp_path / "f",
    )
    assert kept.metrics["train_frames"] == 3 * 30  # episodes with R = 3, 4, 5
    weighted = train(TINY_CHUNK, replace(config, objective="awbc"), frames, tmp_path / "w")
    assert weighted.metrics["train_frames"] == 6 * 30
    assert weighted.metrics["effective_frames"] < 6 * 30
    with pytest.raises(ObjectiveError, match="'reward' column"):
        train(TINY_CHUNK, replace(config, objective="awbc"), toy_frames(), tmp_path / "x")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_asking_for_cuda_without_a_gpu_names_the_device(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="device"):
        train(TINY_CHUNK, TrainConfig(device="cuda"), toy_frames(), tmp_path)
