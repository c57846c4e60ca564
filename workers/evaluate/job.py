"""The body of the ``evaluate`` job: roll a registered policy out on held-out seeds.

Loads the policy's checkpoint (``artifacts/policies/{id}/``), rolls it out once per seed
from ``seed_start`` in the worker's own simulation (`workers.evaluate.rollout`), reporting
episodes done and the running success rate as progress (a cancel stops it within about a
second of simulated time), and hands `run_job` a publish step that, in the transaction that
marks the job succeeded, stores the evaluation (`record_evaluation`, one row per job id:
a rerun after a crash replaces its own row) and copies its headline numbers into the
policy's ``metrics["evaluation"]``.

A checkpoint folder whose ``config.json`` is ``{"baseline": "expert"}`` (or ``"random"``)
evaluates that reference policy (`workers.evaluate.baselines`), so the scripted expert can
sit in a comparison next to trained policies.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from sqlalchemy.orm import Session

from backend.policies.models import Policy as PolicyRow
from backend.policies.repository import record_evaluation
from sim_fleet.seeds import evaluation_seeds
from sim_fleet.tasks import get_task
from workers.evaluate.baselines import ExpertPolicy, RandomPolicy
from workers.evaluate.rollout import EpisodeOutcome, rollout
from workers.evaluate.stats import summarize
from workers.runtime import JobContext, JobInputError, JobOutcome
from workers.train.checkpoint import CheckpointError
from workers.train.runtime import ChunkExecutor, LoadedPolicy, Policy

BASELINES = {"expert": ExpertPolicy, "random": RandomPolicy}
DEFAULT_ACTION_STEPS = 8


def load_policy(folder: Path, device: str = "auto") -> Policy:
    """The policy saved in checkpoint ``folder`` (or the baseline its config names).

    Raises:
        JobInputError: the folder or its config.json cannot be read, or names no policy.
    """
    try:
        config = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError) as exc:
        raise JobInputError(f"checkpoint {folder.name} cannot be read: {exc}") from None
    baseline = config.get("baseline") if isinstance(config, dict) else None
    if baseline is not None:
        if baseline not in BASELINES:
            raise JobInputError(f"unknown baseline {baseline!r}; expected one of {list(BASELINES)}")
        return BASELINES[baseline]()  # type: ignore[no-any-return]
    try:
        return LoadedPolicy.load(folder, device=device)
    except (CheckpointError, ValueError) as exc:  # ConfigError, FeatureError
        raise JobInputError(f"checkpoint {folder.name} cannot be loaded: {exc}") from None


def _executor_for(policy: Policy) -> Callable[[int], ChunkExecutor]:
    """A trained policy's executor is set up as it was trained to run (ensembling for the
    chunk head); a baseline's replans every `DEFAULT_ACTION_STEPS` steps."""
    if isinstance(policy, LoadedPolicy):
        return policy.make_executor
    return lambda n: ChunkExecutor(n, n_action_steps=DEFAULT_ACTION_STEPS)


def run_evaluate_job(ctx: JobContext) -> JobOutcome:
    """Evaluate the job's policy and publish the result (module docstring)."""
    params = ctx.params
    policy_id = str(params["policy_id"])
    task = get_task(str(params["task"]))
    episodes = int(params["episodes"])
    seeds = evaluation_seeds(int(params["seed_start"]), episodes)
    ctx.report(0.0, "loading the policy", force=True)
    policy = load_policy(ctx.settings.storage_dir / str(params["checkpoint_path"]))
    progress = {"share": 0.0, "message": f"0/{episodes} episodes"}

    def on_episode(outcome: EpisodeOutcome, done: Sequence[EpisodeOutcome]) -> None:
        successes = sum(o.success for o in done)
        progress["share"] = len(done) / episodes
        progress["message"] = (
            f"{len(done)}/{episodes} episodes, {successes} succeeded ({successes / len(done):.0%})"
        )
        ctx.report(len(done) / episodes, str(progress["message"]), force=len(done) == episodes)

    def on_tick() -> None:
        # Between episodes too: a cancel stops the job within a second of simulated time.
        ctx.report(float(progress["share"]), str(progress["message"]))

    outcomes = rollout(
        policy,
        task.name,
        seeds,
        robots=int(params.get("robots", 10)),
        executor=_executor_for(policy),
        on_episode=on_episode,
        on_tick=on_tick,
    )
    summary = summarize(task, outcomes)
    headline = {k: v for k, v in summary.items() if k != "per_seed"}

    def publish(db: Session) -> None:
        evaluation = record_evaluation(db, policy_id, ctx.job_id, summary)
        row = db.get(PolicyRow, policy_id)
        assert row is not None  # record_evaluation checked it
        # A new dict: the JSON column sees the change.
        row.metrics = {**(row.metrics or {}), "evaluation": {**headline, "id": evaluation.id}}

    return JobOutcome(result={"policy_id": policy_id, **headline}, publish=publish)
