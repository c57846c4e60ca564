"""How well the needs-help detectors do (``dfactory experiment needs-help``).

Rolls out labelled sources on held-out seeds with every detector following every episode
(`rollout(help_configs=…)`): the scripted expert (successes), the expert with each fault of
`workers.evaluate.perturbed` injected, the random baseline, and a trained policy when given.
An episode's label is its outcome. Per source and detector it reports recall (failed
episodes with an alarm), false alarms (successful episodes with one) and the lead time from
the alarm to the episode's end; ``combined`` is all detectors at once, as the fleet runs
them (one alarm per episode, the first reason).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim_fleet.seeds import EVALUATION_SEED_START, evaluation_seeds
from sim_fleet.tasks.needs_help import REASONS, HelpConfig
from workers.evaluate.baselines import ExpertPolicy, RandomPolicy
from workers.evaluate.perturbed import FAULTS, PerturbedExpert
from workers.evaluate.rollout import EpisodeOutcome, rollout
from workers.train.runtime import ChunkExecutor, LoadedPolicy, Policy

BASELINES = ("expert", *(f"expert_{fault}" for fault in FAULTS), "random")
COMBINED = "combined"


def _source(name: str, seed: int) -> Policy:
    if name == "expert":
        return ExpertPolicy()
    if name == "random":
        return RandomPolicy(seed=seed)
    if name.startswith("expert_") and name.removeprefix("expert_") in FAULTS:
        return PerturbedExpert(name.removeprefix("expert_"), seed=seed)
    raise ValueError(f"unknown baseline {name!r}; valid baselines are {list(BASELINES)}")


def score(outcomes: Sequence[EpisodeOutcome], detectors: Sequence[str]) -> dict[str, Any]:
    """Recall, false alarms and lead times of each detector over labelled outcomes.

    ``outcomes[k].alarms[j]`` is detector ``detectors[j]``'s alarm on episode k.
    """
    failed = [o for o in outcomes if not o.success]
    succeeded = [o for o in outcomes if o.success]
    table: dict[str, Any] = {}
    for j, name in enumerate(detectors):
        caught = [o for o in failed if o.alarms[j] is not None]
        false = [o for o in succeeded if o.alarms[j] is not None]
        leads = [o.duration_s - o.alarms[j].t_s for o in caught]  # type: ignore[union-attr]
        row: dict[str, Any] = {
            "caught": len(caught),
            "recall": round(len(caught) / len(failed), 3) if failed else None,
            "false_alarms": len(false),
            "false_alarm_rate": round(len(false) / len(succeeded), 3) if succeeded else None,
            "lead_s_median": round(float(np.median(leads)), 2) if leads else None,
        }
        if name == COMBINED:
            reasons = [o.alarms[j].reason for o in caught + false]  # type: ignore[union-attr]
            row["reasons"] = {r: reasons.count(r) for r in REASONS if r in reasons}
        table[name] = row
    return {
        "episodes": len(outcomes),
        "failures": len(failed),
        "successes": len(succeeded),
        "detectors": table,
    }


def run_needs_help_experiment(
    *,
    tasks: Sequence[str] = ("pick_place",),
    baselines: Sequence[str] = BASELINES,
    policy_path: Path | None = None,
    episodes: int = 20,
    robots: int = 10,
    config: HelpConfig | None = None,
    device: str = "cpu",
    seed: int = 0,
    log: Callable[[str], None] = lambda _m: None,
) -> dict[str, Any]:
    """Roll every source out on ``episodes`` held-out seeds per task; the JSON summary.

    Raises:
        ValueError: an unknown baseline (listing the valid ones).
        UnknownTaskError: an unknown task.
    """
    base = config or HelpConfig()
    detectors = [*REASONS, COMBINED]
    configs = [dataclasses.replace(base, reasons=(r,)) for r in REASONS] + [base]
    sources: list[tuple[str, Callable[[], Policy], Callable[[int], ChunkExecutor]]] = [
        (name, lambda name=name: _source(name, seed), ChunkExecutor) for name in baselines
    ]
    if policy_path is not None:
        loaded = LoadedPolicy.load(policy_path, device=device)
        sources.append(("policy", lambda: loaded, loaded.make_executor))
    seeds = evaluation_seeds(EVALUATION_SEED_START, episodes)
    results: dict[str, Any] = {}
    everything: list[EpisodeOutcome] = []
    for task in tasks:
        for name, make, executor in sources:
            log(f"{task}: {name} on {episodes} seeds")
            outcomes = rollout(
                make(), task, seeds, robots=robots, executor=executor, help_configs=configs
            )
            results.setdefault(name, {})[task] = score(outcomes, detectors)
            everything += outcomes
    return {
        "tasks": list(tasks),
        "episodes_per_source": episodes,
        "thresholds": {k: v for k, v in dataclasses.asdict(base).items() if k != "reasons"},
        "sources": results,
        "overall": score(everything, detectors),
    }
