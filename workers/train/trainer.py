"""The training loop: one function, `train`, shared by the train job and `dfactory train`.

Episodes are split into train and validation by a seeded permutation (never frames of one
episode on both sides). Every step draws its batch from a per-epoch permutation seeded by
(seed, epoch) and reseeds torch with (seed, step) before the forward pass, so the run is a
pure function of the configs and the data: the same seed gives the same losses, and a run
resumed from a checkpoint continues exactly as if it had never stopped (the checkpoint holds
the model, AdamW's and the scheduler's state, the step and the loss history).

After every epoch (and after the last step) the mean train loss of the epoch and the loss on
held-out episodes go to ``progress``; ``should_stop`` is asked before every step. The run ends
with the policy folder ``{out_dir}/policy`` (`checkpoint.write_policy`).
"""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from backend import __version__
from workers.train import checkpoint, objectives
from workers.train.configuration import ConfigError, PolicyConfig, TrainConfig
from workers.train.features import (
    FeatureLayout,
    TrainingFramesLike,
    action_anchor,
    actions_from_columns,
    build_layout,
    chunk_rows,
    episode_end_rows,
    observation_from_columns,
)
from workers.train.modeling import build_model

VAL_BATCH = 1024
POLICY_DIR = "policy"


class TrainingCancelled(Exception):
    """``should_stop`` returned True; `step` steps were done (the last checkpoint stays)."""

    def __init__(self, step: int) -> None:
        super().__init__(f"training stopped on request after {step} steps")
        self.step = step


@dataclass(frozen=True)
class TrainProgress:
    """Where a run stands, reported after each epoch.

    step, steps: steps done and planned; epoch: epochs completed (the last may be partial);
    train_loss: mean loss of the epoch's steps; val_loss: on the held-out episodes (None
    without them); lr: the learning rate of the last step; elapsed_s: training time so far
    [s], summed over resumed attempts; samples_per_s: frames per second of this attempt.
    """

    step: int
    steps: int
    epoch: int
    train_loss: float
    val_loss: float | None
    lr: float
    elapsed_s: float
    samples_per_s: float

    @property
    def fraction(self) -> float:
        return self.step / self.steps

    def to_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "steps": self.steps,
            "epoch": self.epoch,
            "train_loss": self.train_loss,
            "val_loss": self.val_loss,
            "lr": self.lr,
            "elapsed_s": self.elapsed_s,
            "samples_per_s": self.samples_per_s,
        }


@dataclass(frozen=True)
class TrainResult:
    """What `train` produced: the policy folder, its metrics and the per-epoch history."""

    checkpoint_dir: Path
    steps_done: int
    metrics: dict[str, Any]
    history: list[dict[str, Any]] = field(default_factory=list)
    resumed_from_step: int | None = None


def resolve_device(name: str) -> torch.device:
    """ "auto" -> CUDA when available, else CPU; "cuda" without a GPU raises ConfigError."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device", "'cuda' was asked for but torch sees no CUDA device")
    return torch.device(name)


# ---------------------------------------------------------------------------- data


@dataclass(frozen=True, eq=False)
class PreparedData:
    """A dataset as tensors on the training device.

    obs: (N, D); actions: (N, 20) per-frame normalized actions; anchors: (N, 20) what a
    chunk observed at each row is taken relative to (`features.action_anchor`); end_rows:
    (N,) one past each row's episode; weights: (N,) loss weights; train_rows, val_rows: the
    rows of each split (frames with weight 0 left out); split: episode ids per side;
    intervention: (N,) True on the frames a supervisor drove.
    """

    layout: FeatureLayout
    obs: Tensor
    actions: Tensor
    anchors: Tensor
    weights: Tensor
    end_rows: NDArray[np.int64]
    train_rows: NDArray[np.int64]
    val_rows: NDArray[np.int64]
    split: dict[str, list[str]]
    intervention: NDArray[np.bool_]


def frame_weights(config: TrainConfig, frames: TrainingFramesLike) -> NDArray[np.float64]:
    """(N,) loss weights: the objective's times who drove the frame
    (`objectives.correction_weights`). Raises ObjectiveError when data is missing."""
    weights = _objective_weights(config, frames)
    if frames.episode_modes is None and frames.intervention is None:
        return weights  # demonstrations only: every multiplier is 1
    modes = frames.episode_modes or ["teleop"] * (len(frames.episode_starts) - 1)
    return weights * objectives.correction_weights(
        modes,
        frames.episode_starts,
        frames.intervention,
        intervention_weight=config.intervention_weight,
        autonomous_weight=config.autonomous_weight,
    )


def _objective_weights(config: TrainConfig, frames: TrainingFramesLike) -> NDArray[np.float64]:
    n = int(frames.episode_starts[-1])
    if config.objective == "bc":
        return objectives.bc_weights(n)
    if config.objective == "awbc":
        if "reward" not in frames.columns:
            raise objectives.ObjectiveError(
                "objective 'awbc' needs per-frame rewards; the dataset has no 'reward' column "
                "(run the rewards job, then rebuild the dataset)"
            )
        return objectives.awbc_weights(
            frames.columns["reward"].reshape(-1),
            frames.episode_starts,
            frames.columns["task_index"].reshape(-1),
            config.awbc_beta,
            config.awbc_max_weight,
        )
    if frames.R is None:
        raise objectives.ObjectiveError(
            "objective 'filter' needs episode returns R; the dataset has none"
        )
    return objectives.filter_weights(
        frames.R,
        frames.episode_starts,
        min_return=config.filter_min_return,
        quantile=config.filter_quantile,
    )


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> NDArray[np.bool_]:
    """(E,) True for validation episodes: round(fraction * E), at least 1 when E >= 2 and
    the fraction is > 0, always leaving one for training."""
    n_val = 0
    if val_fraction > 0 and n_episodes >= 2:
        n_val = min(max(round(val_fraction * n_episodes), 1), n_episodes - 1)
    is_val = np.zeros(n_episodes, dtype=bool)
    is_val[np.random.default_rng([seed, 7]).permutation(n_episodes)[:n_val]] = True
    return is_val


def prepare_data(
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    frames: TrainingFramesLike,
    device: torch.device,
) -> PreparedData:
    """Features, weights and the split of a dataset (see `PreparedData`)."""
    layout = build_layout(
        frames,
        policy_config.horizon,
        policy_config.use_subtask,
        relative=policy_config.relative,
        joints=policy_config.observe_joints,
        absolute_objects=policy_config.observe_object_pos or not policy_config.relative,
    )
    obs = observation_from_columns(layout, frames.columns)
    actions = actions_from_columns(layout, frames.columns)
    n_rows = actions.shape[0]
    anchors = action_anchor(layout, frames.columns["observation.ee_pos"].reshape(n_rows, 2, 3))
    weights = frame_weights(train_config, frames)
    episode = np.asarray(frames.episode_index, dtype=np.int64).reshape(-1)
    # episode_index may count episodes of a larger build; rows are what episode_starts says.
    starts = np.asarray(frames.episode_starts, dtype=np.int64)
    ordinal = np.repeat(np.arange(starts.size - 1), np.diff(starts))
    if ordinal.size != episode.size:
        raise ValueError(f"episode_starts covers {ordinal.size} rows, the columns {episode.size}")
    is_val = split_episodes(starts.size - 1, train_config.val_fraction, train_config.seed)
    used = weights > 0
    rows = np.arange(ordinal.size, dtype=np.int64)
    train_rows = rows[used & ~is_val[ordinal]]
    val_rows = rows[used & is_val[ordinal]]
    if train_rows.size == 0:
        raise objectives.ObjectiveError(
            "no training frame is left after the split and filter (with autonomous_weight 0, "
            "a dataset of policy episodes needs supervised corrections or demonstrations)"
        )
    intervention = np.zeros(ordinal.size, dtype=bool)
    if frames.intervention is not None:
        intervention = np.asarray(frames.intervention, dtype=bool).reshape(-1)
    ids = list(frames.episode_ids)
    return PreparedData(
        layout=layout,
        obs=torch.from_numpy(obs).to(device),
        actions=torch.from_numpy(actions).to(device),
        anchors=torch.from_numpy(anchors).to(device),
        weights=torch.from_numpy(weights.astype(np.float32)).to(device),
        end_rows=episode_end_rows(ordinal, starts),
        train_rows=train_rows,
        val_rows=val_rows,
        split={
            "train": [ids[i] for i in np.flatnonzero(~is_val)],
            "val": [ids[i] for i in np.flatnonzero(is_val)],
        },
        intervention=intervention,
    )


def make_batch(data: PreparedData, rows: NDArray[np.int64], horizon: int) -> dict[str, Tensor]:
    """The batch of dataset ``rows``: obs (B, D), action (B, H, 20), action_is_pad (B, H)."""
    chunk, pad = chunk_rows(rows, data.end_rows, horizon)
    device = data.obs.device
    index = torch.from_numpy(rows).to(device)
    return {
        "obs": data.obs[index],
        "action": data.actions[torch.from_numpy(chunk).to(device)] - data.anchors[index][:, None],
        "action_is_pad": torch.from_numpy(pad).to(device),
    }


# ---------------------------------------------------------------------------- schedule


def lr_factor(step: int, config: TrainConfig) -> float:
    """Multiplier of lr at ``step`` (0-based): linear warm-up, then cosine or constant."""
    if config.warmup_steps and step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    if config.schedule == "constant":
        return 1.0
    span = max(1, config.steps - config.warmup_steps)
    progress = min(1.0, (step - config.warmup_steps) / span)
    cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
    return config.min_lr_ratio + (1.0 - config.min_lr_ratio) * cosine


def _step_seed(seed: int, step: int) -> int:
    return (seed * 1_000_003 + step * 7919 + 12345) % (2**63 - 1)


class _Loop:
    """The state one run carries between steps (saved in every checkpoint)."""

    def __init__(
        self,
        policy_config: PolicyConfig,
        train_config: TrainConfig,
        data: PreparedData,
        device: torch.device,
    ) -> None:
        self.pc, self.tc, self.data, self.device = policy_config, train_config, data, device
        torch.manual_seed(train_config.seed)
        self.model: nn.Module = build_model(
            policy_config, data.layout.obs_dim, data.layout.action_dim
        ).to(device)
        self.optimizer = torch.optim.AdamW(
            self.model.parameters(), lr=train_config.lr, weight_decay=train_config.weight_decay
        )
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, train_config)
        )
        batch = min(train_config.batch_size, data.train_rows.size)
        self.batch_size = batch
        self.steps_per_epoch = max(1, data.train_rows.size // batch)
        self.step = 0
        self.history: list[dict[str, Any]] = []
        self.epoch_loss_sum = 0.0
        self.epoch_steps = 0
        self.elapsed_s = 0.0

    # -- checkpoint state

    def state(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "history": self.history,
            "epoch_loss_sum": self.epoch_loss_sum,
            "epoch_steps": self.epoch_steps,
            "elapsed_s": self.elapsed_s,
            "configs": {"policy": self.pc.to_dict(), "train": self.tc.to_dict()},
            "torch_rng": torch.get_rng_state(),
        }

    def load(self, state: Mapping[str, Any]) -> None:
        saved = state["configs"]
        if saved != {"policy": self.pc.to_dict(), "train": self.tc.to_dict()}:
            raise checkpoint.CheckpointError(
                "the checkpoint in this folder was made with other configs; pass resume=False "
                "or another folder"
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step = int(state["step"])
        self.history = list(state["history"])
        self.epoch_loss_sum = float(state["epoch_loss_sum"])
        self.epoch_steps = int(state["epoch_steps"])
        self.elapsed_s = float(state["elapsed_s"])

    # -- steps

    def batch_rows(self, step: int) -> NDArray[np.int64]:
        epoch, j = divmod(step, self.steps_per_epoch)
        order = np.random.default_rng([self.tc.seed, 1, epoch]).permutation(self.data.train_rows)
        rows: NDArray[np.int64] = order[j * self.batch_size : (j + 1) * self.batch_size]
        return rows

    def train_step(self) -> float:
        rows = self.batch_rows(self.step)
        torch.manual_seed(_step_seed(self.tc.seed, self.step))
        self.model.train()
        batch = make_batch(self.data, rows, self.pc.horizon)
        weights = self.data.weights[torch.from_numpy(rows).to(self.device)]
        loss, _ = self.model.loss(batch, weights)  # type: ignore[operator]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.tc.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.model.parameters(), self.tc.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        value = float(loss.detach())
        self.epoch_loss_sum += value
        self.epoch_steps += 1
        return value

    @torch.no_grad()
    def validation_loss(self) -> float | None:
        """Unweighted loss on (at most val_max_frames of) the held-out episodes."""
        rows = self.data.val_rows
        if rows.size == 0:
            return None
        if rows.size > self.tc.val_max_frames:
            rows = np.sort(
                np.random.default_rng([self.tc.seed, 3]).choice(
                    rows, self.tc.val_max_frames, replace=False
                )
            )
        torch.manual_seed(_step_seed(self.tc.seed, -1))
        self.model.eval()
        total, count = 0.0, 0
        for lo in range(0, rows.size, VAL_BATCH):
            part = rows[lo : lo + VAL_BATCH]
            _, per_sample = self.model.loss(make_batch(self.data, part, self.pc.horizon))  # type: ignore[operator]
            total += float(per_sample.sum())
            count += part.size
        return total / count

    def end_epoch(self, started_step: int, attempt_s: float) -> TrainProgress:
        record = TrainProgress(
            step=self.step,
            steps=self.tc.steps,
            epoch=len(self.history) + 1,
            train_loss=self.epoch_loss_sum / max(1, self.epoch_steps),
            val_loss=self.validation_loss(),
            lr=float(self.optimizer.param_groups[0]["lr"]),
            elapsed_s=self.elapsed_s,
            samples_per_s=(self.step - started_step) * self.batch_size / max(attempt_s, 1e-9),
        )
        self.history.append(record.to_dict())
        self.epoch_loss_sum, self.epoch_steps = 0.0, 0
        return record


def default_threads() -> int:
    """Half the cores, 1 to 4: the rest stay with teleop and the fleet. Small nets gain
    little from more, and oversubscribed threads spin (twenty times slower when two cores
    are shared with other work)."""
    return max(1, min(4, (os.cpu_count() or 1) // 2))


def train(
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    frames: TrainingFramesLike,
    out_dir: Path,
    *,
    progress: Callable[[TrainProgress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    resume: bool = True,
) -> TrainResult:
    """Train a policy on ``frames``; checkpoints and the final policy go under ``out_dir``.

    With ``resume`` the newest checkpoint in ``out_dir/checkpoints`` is continued (it must
    have been made with the same configs); without, old checkpoints are removed first.
    Exceptions raised by ``progress`` propagate (a job's cancel signal, for example).

    Raises:
        TrainingCancelled: ``should_stop()`` returned True before a step.
        ConfigError: device "cuda" without a GPU.
        FeatureError, ObjectiveError: the dataset lacks a column, statistic or reward.
        CheckpointError: the checkpoint to resume was made with other configs.
    """
    device = resolve_device(train_config.device)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(train_config.num_threads or default_threads())
    try:
        return _train(
            policy_config,
            train_config,
            frames,
            Path(out_dir),
            device,
            progress,
            should_stop,
            resume,
        )
    finally:
        torch.set_num_threads(previous_threads)


def _train(
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    frames: TrainingFramesLike,
    out_dir: Path,
    device: torch.device,
    progress: Callable[[TrainProgress], None] | None,
    should_stop: Callable[[], bool] | None,
    resume: bool,
) -> TrainResult:
    out_dir.mkdir(parents=True, exist_ok=True)
    data = prepare_data(policy_config, train_config, frames, device)
    loop = _Loop(policy_config, train_config, data, device)
    resumed_from = None
    if resume:
        state = checkpoint.latest_training_state(out_dir, device)
        if state is not None:
            loop.load(state)
            resumed_from = loop.step
    else:
        checkpoint.remove_training_states(out_dir)
    started_step, started = loop.step, time.perf_counter()
    last_tick = started
    while loop.step < train_config.steps:
        if should_stop is not None and should_stop():
            raise TrainingCancelled(loop.step)
        loop.train_step()
        now = time.perf_counter()
        # Wall time of this attempt's steps, validation and checkpoints, summed over attempts.
        loop.elapsed_s += now - last_tick
        last_tick = now
        if loop.step % loop.steps_per_epoch == 0 or loop.step == train_config.steps:
            record = loop.end_epoch(started_step, now - started)
            if progress is not None:
                progress(record)
        if loop.step % train_config.checkpoint_every == 0 or loop.step == train_config.steps:
            checkpoint.save_training_state(out_dir, loop.step, loop.state())
    metrics = _metrics(loop, data, time.perf_counter() - started, started_step)
    policy_dir = checkpoint.write_policy(
        out_dir / POLICY_DIR,
        loop.model,
        _saved_config(policy_config, train_config, data.layout, frames),
        dict(frames.stats),
        metrics,
        loop.history,
        title=f"{policy_config.head} / {train_config.objective}: "
        f"{_dataset_name(frames)} ({loop.step} steps)",
    )
    return TrainResult(
        checkpoint_dir=policy_dir,
        steps_done=loop.step,
        metrics=metrics,
        history=list(loop.history),
        resumed_from_step=resumed_from,
    )


def _dataset_name(frames: TrainingFramesLike) -> str:
    return str(frames.manifest.get("name") or frames.manifest.get("dataset_id") or "dataset")


def _metrics(
    loop: _Loop, data: PreparedData, attempt_s: float, started_step: int
) -> dict[str, Any]:
    last = loop.history[-1]
    vals = [h["val_loss"] for h in loop.history if h["val_loss"] is not None]
    w = data.weights[torch.from_numpy(data.train_rows).to(data.weights.device)].double()
    corrections = data.intervention[data.train_rows]
    return {
        "steps": loop.step,
        "epochs": len(loop.history),
        "train_loss": last["train_loss"],
        "val_loss": last["val_loss"],
        "best_val_loss": min(vals) if vals else None,
        "train_seconds": loop.elapsed_s,
        "samples_per_s": (loop.step - started_step) * loop.batch_size / max(attempt_s, 1e-9),
        "batch_size": loop.batch_size,
        "device": str(loop.device),
        "train_frames": int(data.train_rows.size),
        "val_frames": int(data.val_rows.size),
        "train_episodes": len(data.split["train"]),
        "val_episodes": len(data.split["val"]),
        "val_episode_ids": data.split["val"],
        # Kish's effective sample size: how many equally weighted frames the weights are worth.
        "effective_frames": float(w.sum() ** 2 / (w**2).sum()),
        # How much of what the policy learns comes from supervisors' corrections.
        "correction_frames": int(np.count_nonzero(corrections)),
        "correction_weight_share": objectives.correction_weight_share(w.cpu().numpy(), corrections),
        "parameters": sum(p.numel() for p in loop.model.parameters()),
    }


def _saved_config(
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    layout: FeatureLayout,
    frames: TrainingFramesLike,
) -> dict[str, Any]:
    manifest = frames.manifest
    return {
        "policy": policy_config.to_dict(),
        "train": train_config.to_dict(),
        "features": layout.to_dict(),
        "dataset": {
            "dataset_id": manifest.get("dataset_id"),
            "name": manifest.get("name"),
            "task": manifest.get("task"),
            "format": manifest.get("format"),
            "reward_artifact_id": manifest.get("reward_artifact_id"),
            "episode_count": len(frames.episode_ids),
            "frame_count": int(frames.episode_starts[-1]),
        },
        "code_version": {
            "dfactory": __version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
    }
