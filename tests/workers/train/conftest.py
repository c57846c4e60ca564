"""Shared datasets and trained policies for the policy tests (built once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.workers.train.support import recorded_dataset, toy_frames
from workers.datasets.training_view import TrainingFrames
from workers.train.configuration import PolicyConfig, TrainConfig
from workers.train.trainer import TrainResult, train

# Small and fast: a few hundred steps of a narrow net, seconds on two CPU cores.
TINY_CHUNK = PolicyConfig(
    head="chunk", horizon=8, n_action_steps=4, hidden_dim=128, n_layers=2, dropout=0.0
)
TINY_FLOW = PolicyConfig(
    head="flow",
    horizon=8,
    n_action_steps=4,
    hidden_dim=256,
    n_layers=2,
    dropout=0.0,
    flow_samples=4,
)
FIT = TrainConfig(
    steps=300,
    batch_size=64,
    lr=3e-3,
    warmup_steps=20,
    val_fraction=0.0,
    checkpoint_every=100,
    num_threads=1,
)


@pytest.fixture(scope="session")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> TrainingFrames:
    return recorded_dataset(tmp_path_factory.mktemp("recorded"))


@pytest.fixture(scope="session")
def toy() -> TrainingFrames:
    return toy_frames()


@pytest.fixture(scope="session")
def chunk_run(toy: TrainingFrames, tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    return train(TINY_CHUNK, FIT, toy, tmp_path_factory.mktemp("chunk"))


@pytest.fixture(scope="session")
def flow_run(toy: TrainingFrames, tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    config = TrainConfig.from_dict({**FIT.to_dict(), "steps": 400, "lr": 2e-3})
    return train(TINY_FLOW, config, toy, tmp_path_factory.mktemp("flow"))


def policy_dir(run: TrainResult) -> Path:
    return run.checkpoint_dir
