"""Policy folders and training states: contents, loading, and writes that crash midway."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from workers.train.checkpoint import (
    CheckpointError,
    latest_training_state,
    read_policy,
    save_training_state,
    write_folder_atomically,
)
from workers.train.trainer import TrainResult

CPU = torch.device("cpu")


def test_the_policy_folder_holds_weights_configs_stats_metrics_and_the_curve(
    chunk_run: TrainResult,
) -> None:
    folder = chunk_run.checkpoint_dir
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["config.json", "loss.png", "metrics.json", "model.safetensors", "stats.json"]
    config = json.loads((folder / "config.json").read_text())
    assert config["policy"]["head"] == "chunk" and config["train"]["steps"] == 300
    assert config["features"]["obs_dim"] == len(config["features"]["obs_mean"])
    assert config["dataset"]["dataset_id"] == "d-toy"
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["steps"] == 300 and len(metrics["history"]) == metrics["epochs"]
    assert (folder / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    weights, read_config = read_policy(folder, CPU)
    assert read_config == config and all(isinstance(v, torch.Tensor) for v in weights.values())


def test_a_crash_mid_write_leaves_the_previous_state_readable(tmp_path: Path) -> None:
    save_training_state(tmp_path, 10, {"step": 10})

    def crash(folder: Path) -> None:
        (folder / "state.pt").write_bytes(b"half a file")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_folder_atomically(tmp_path / "checkpoints" / "step_00000020", crash)
    # A SIGKILL leaves the staging folder behind; readers never look at it.
    leftover = tmp_path / "checkpoints" / ".staging-step_00000030-dead"
    leftover.mkdir()
    (leftover / "state.pt").write_bytes(b"torn")
    state = latest_training_state(tmp_path, CPU)
    assert state is not None and state["step"] == 10
    save_training_state(tmp_path, 20, {"step": 20})
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step_00000020"]


def test_a_folder_that_is_not_a_policy_is_named(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"no config\.json"):
        read_policy(tmp_path, CPU)
    (tmp_path / "config.json").write_text(json.dumps({"format": "other/1"}))
    with pytest.raises(CheckpointError, match=r"format 'other/1'"):
        read_policy(tmp_path, CPU)
