"""One behaviour-cloning experiment end to end, in process: demonstrations → dataset →
policy → evaluation on held-out seeds (``dfactory experiment bc``).

Bot tutors (`bots.demonstrations`, each episode in its own sampled operator style)
record demonstrations on training seeds until ``demos`` of them succeeded; the dataset job's
builder makes their VN (or uniform, raw-rate) dataset; the trainer fits a policy; the
evaluator rolls it out on ``eval_episodes`` held-out seeds. Nothing touches a database,
Redis or the live fleet: everything lives under ``work_dir``.
"""

from __future__ import annotations

import datetime as dt
import time
import uuid
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any

from bots.demonstrations import record_demonstration
from bots.style import sample_style
from sim_fleet.seeds import EVALUATION_SEED_START, evaluation_seeds
from sim_fleet.tasks import get_task
from sim_fleet.world import World
from workers.datasets.training_view import load_training_frames
from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
from workers.evaluate.rollout import rollout
from workers.evaluate.stats import summarize
from workers.train.configuration import ConfigError, PolicyConfig, TrainConfig
from workers.train.runtime import LoadedPolicy
from workers.train.trainer import train
from workers.vn import VNParams

# Recording stops after this many tries per demonstration wanted (styles that give up fail).
MAX_TRIES_PER_DEMO = 3


def record_demonstrations(
    work_dir: Path,
    task: str,
    demos: int,
    *,
    seed: int = 0,
    log: Callable[[str], None] = lambda _m: None,
) -> tuple[list[EpisodeSource], dict[str, Any]]:
    """Record bot demonstrations under ``work_dir/storage`` until ``demos`` succeeded;
    returns the successful episodes and what it took (recorded, seconds).

    Raises:
        RuntimeError: not enough demonstrations succeeded within the tries allowed.
    """
    storage = work_dir / "storage"
    world = World(1, control_hz=50.0)
    started = time.perf_counter()
    sources: list[EpisodeSource] = []
    tried = 0
    while len(sources) < demos:
        if tried >= MAX_TRIES_PER_DEMO * demos:
            raise RuntimeError(f"only {len(sources)} of {tried} demonstrations succeeded")
        style_seed = seed * 100_003 + tried
        demo = record_demonstration(
            world,
            storage,
            uuid.uuid4().hex,
            task,
            sample_style(style_seed),
            seed=style_seed,
            tutor_id=None,
            started_at=dt.datetime.now(dt.UTC),
        )
        tried += 1
        if demo.finished["outcome"] == "success":
            sources.append(EpisodeSource(demo.episode_id, storage / demo.finished["file_path"]))
            if len(sources) % 25 == 0:
                log(f"{len(sources)}/{demos} demonstrations ({tried} recorded)")
    return sources, {
        "demos_recorded": tried,
        "record_seconds": round(time.perf_counter() - started, 1),
    }


def record_dataset(
    work_dir: Path,
    task: str,
    demos: int,
    *,
    selection: str = "vn",
    rate_hz: float = 10.0,
    seed: int = 0,
    log: Callable[[str], None] = lambda _m: None,
) -> tuple[Path, dict[str, Any]]:
    """Record ``demos`` successful demonstrations and build their dataset; returns its
    folder and what it took (recorded, used, seconds).

    Raises:
        RuntimeError: not enough demonstrations succeeded within the tries allowed.
    """
    sources, facts = record_demonstrations(work_dir, task, demos, seed=seed, log=log)
    out = work_dir / f"dataset-{selection}"
    out.mkdir(parents=True)
    started = time.perf_counter()
    build_vn_dataset(
        sources,
        VNParams(rate_hz=rate_hz),
        out,
        name=f"{task} {demos} demos",
        task=task,
        dataset_id=f"experiment-{selection}",
        selection=selection,
        subtasks=get_task(task).subtasks,
    )
    return out, {**facts, "dataset_seconds": round(time.perf_counter() - started, 1)}


def run_bc_experiment(
    work_dir: Path,
    *,
    task: str = "pick_place",
    demos: int = 100,
    dataset: Path | None = None,
    selection: str = "vn",
    head: str = "chunk",
    objective: str = "bc",
    steps: int = 2000,
    eval_episodes: int = 100,
    robots: int = 10,
    device: str = "auto",
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    log: Callable[[str], None] = lambda _m: None,
) -> dict[str, Any]:
    """Record (unless ``dataset`` is given), train and evaluate; returns the JSON summary.

    overrides: further `PolicyConfig` / `TrainConfig` fields by name (``n_action_steps``,
    ``lr``…).

    Raises:
        ConfigError: an unknown or invalid field in ``overrides``.
    """
    policy_fields = {f.name for f in fields(PolicyConfig)}
    train_fields = {f.name for f in fields(TrainConfig)}
    extra = dict(overrides or {})
    unknown = sorted(set(extra) - policy_fields - train_fields)
    if unknown:
        raise ConfigError(
            unknown[0], f"unknown field; valid: {sorted(policy_fields | train_fields)}"
        )
    policy_config = PolicyConfig.from_dict(
        {"head": head, **{k: v for k, v in extra.items() if k in policy_fields}}
    )
    train_config = TrainConfig.from_dict(
        {
            "steps": steps,
            "objective": objective,
            "device": device,
            "seed": seed,
            **{k: v for k, v in extra.items() if k in train_fields},
        }
    )
    facts: dict[str, Any] = {}
    if dataset is None:
        dataset, facts = record_dataset(
            work_dir, task, demos, selection=selection, seed=seed, log=log
        )
    frames = load_training_frames(dataset)
    log(f"training {head}/{objective} on {len(frames.episode_ids)} episodes")
    started = time.perf_counter()
    result = train(
        policy_config,
        train_config,
        frames,
        work_dir / f"run-{head}-{objective}",
    )
    train_s = time.perf_counter() - started
    policy = LoadedPolicy.load(result.checkpoint_dir, device=device)
    log(f"evaluating on {eval_episodes} held-out seeds")
    started = time.perf_counter()
    outcomes = rollout(
        policy,
        task,
        evaluation_seeds(EVALUATION_SEED_START, eval_episodes),
        robots=robots,
        executor=policy.make_executor,
    )
    summary = summarize(get_task(task), outcomes)
    return {
        "task": task,
        "demos": len(frames.episode_ids),
        "selection": selection if facts else frames.manifest.get("selection", "vn"),
        "dataset_frames": int(frames.episode_index.shape[0]),
        "head": head,
        "objective": objective,
        "steps": result.steps_done,
        "overrides": extra,
        "train_seconds": round(train_s, 1),
        "success_rate": summary["success_rate"],
        "success_ci95": [summary["ci_low"], summary["ci_high"]],
        "eval_episodes": summary["episodes"],
        "median_success_s": summary["median_success_s"],
        "subtask_rates": summary["subtask_rates"],
        "eval_seconds": round(time.perf_counter() - started, 1),
        "final_val_loss": result.metrics.get("val_loss"),
        **facts,
    }
