"""Reward-weighted vs plain behaviour cloning on a mixed-quality set
(``dfactory experiment rewards``).

The factory's whole label → reward → dataset path runs on a private stack (Redis, the API, a
Celery worker; no fleet): bot tutors record demonstrations on training seeds, half of them in
a clumsy style (`bots.style.clumsy_style`: slow, dawdling, fumbling one grasp in four and
giving up now and then); the recordings are announced on the fleet bus and registered by
the API; bot labelers label them over HTTP (rubric answers, quality, thumbs, markers,
pairwise comparisons) with their noise models; the ``rewards`` job fuses the labels into R
and per-frame reward tracks; the ``velocity_normalization`` job builds the dataset with
those rewards (of the finished episodes: an episode given up ends ``failed`` and no dataset
takes it, so the set mixes careful and clumsy successes). Then, in process, one policy per
arm is trained with the same steps on the same frames and evaluated on the same held-out
seeds:

- ``bc``: plain BC, every frame weighs 1;
- ``awbc``: advantage-weighted BC from the reward tracks (DF1 §4.3);
- ``filter``: BC on the episodes whose R is in the upper half (filtering by R).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from statistics import fmean
from typing import Any

import httpx
import redis

from bots import accounts
from bots.bench import PrivateStack
from bots.demonstrations import (
    Demonstration,
    announce,
    record_demonstrations,
    wait_until_registered,
)
from bots.labeler_runner import run_labelers, summarize_labelers
from bots.style import OperatorStyle, clumsy_style, sample_style

ARMS = ("bc", "awbc", "filter")
# Labels per episode and kind: enough that the bots' noise averages out (as the reward test).
DEFAULT_TARGETS = {"mcq": 3, "quality": 3, "thumbs": 1, "markers": 1, "comparison": 6}
PAGE = 500  # the API's largest page
# How long a job of the experiment may take before the run gives up [s].
JOB_TIMEOUT_S = 1800.0


@dataclass(frozen=True)
class RewardExperimentSettings:
    """One run.

    episodes: demonstrations recorded (successes and failures); clumsy_share: the share of
        them recorded in a clumsy style.
    labelers: bot labelers; steps: optimizer steps per arm; eval_episodes: held-out seeds.
    awbc_beta: β of the advantage weights; filter_quantile: the R quantile "filter" keeps.
    """

    task: str = "pick_place"
    episodes: int = 120
    clumsy_share: float = 0.5
    labelers: int = 4
    steps: int = 2000
    eval_episodes: int = 100
    eval_robots: int = 10
    awbc_beta: float = 1.0
    filter_quantile: float = 0.5
    arms: tuple[str, ...] = ARMS
    device: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = sorted(set(self.arms) - set(ARMS))
        if unknown or not self.arms:
            raise ValueError(f"arms must be among {list(ARMS)}, got {list(self.arms)}")
        if not 0.0 <= self.clumsy_share <= 1.0:
            raise ValueError(f"clumsy_share must lie in [0, 1], got {self.clumsy_share}")


def _is_clumsy(index: int, share: float) -> bool:
    """Whether demonstration ``index`` is a clumsy one: ``share`` of them, spread evenly."""
    return math.floor((index + 1) * share) > math.floor(index * share)


def _record(
    storage: Path, settings: RewardExperimentSettings, tutor_ids: Sequence[int]
) -> tuple[list[Demonstration], set[str]]:
    """The demonstrations (clumsy ones spread evenly through the set) and the clumsy ids."""
    share = settings.clumsy_share

    def style_for(index: int, style_seed: int) -> OperatorStyle:
        return clumsy_style(style_seed) if _is_clumsy(index, share) else sample_style(style_seed)

    demos = record_demonstrations(
        storage,
        settings.episodes,
        [settings.task],
        tutor_ids,
        seed=settings.seed,
        style_for=style_for,
    )
    clumsy = {d.episode_id for k, d in enumerate(demos) if _is_clumsy(k, share)}
    return demos, clumsy


def _run_job(http: httpx.Client, kind: str, params: dict[str, Any]) -> dict[str, Any]:
    """Submit a job, wait for the stack's worker to finish it; its result.

    Raises:
        RuntimeError: the job failed or did not finish in time.
    """
    res = http.post("/api/jobs", json={"kind": kind, "params": params})
    if res.status_code != 201:
        raise RuntimeError(f"{kind} job refused: {res.status_code} {res.text[:300]}")
    job_id = res.json()["id"]
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline:
        job = http.get(f"/api/jobs/{job_id}").json()
        if job["status"] == "succeeded":
            return dict(job["result"] or {})
        if job["status"] in ("failed", "cancelled"):
            raise RuntimeError(f"{kind} job {job['status']}: {job['error']}")
        time.sleep(1.0)
    raise RuntimeError(f"{kind} job {job_id} did not finish within {JOB_TIMEOUT_S:.0f} s")


def _reward_facts(
    http: httpx.Client, task: str, demos: Sequence[Demonstration], clumsy: set[str]
) -> dict[str, Any]:
    """Mean R of the careful and the clumsy, the successes and the failures."""
    r: dict[str, float] = {}
    for offset in range(0, len(demos), PAGE):
        page = http.get("/api/rewards", params={"task": task, "limit": PAGE, "offset": offset})
        page.raise_for_status()
        r.update(
            (item["episode_id"], item["reward"])
            for item in page.json()["items"]
            if item["reward"] is not None
        )
    outcome = {d.episode_id: d.finished["outcome"] for d in demos}

    def mean(ids: Sequence[str]) -> float | None:
        values = [r[e] for e in ids if e in r]
        return round(fmean(values), 2) if values else None

    ids = [d.episode_id for d in demos]
    return {
        "episodes_with_R": len(r),
        "mean_R_careful": mean([e for e in ids if e not in clumsy]),
        "mean_R_clumsy": mean([e for e in ids if e in clumsy]),
        "mean_R_success": mean([e for e in ids if outcome[e] == "success"]),
        "mean_R_failure": mean([e for e in ids if outcome[e] != "success"]),
    }


def _label_and_build(
    stack: PrivateStack, settings: RewardExperimentSettings, log: Callable[[str], None]
) -> dict[str, Any]:
    """Record, register, label, reward and build both datasets on the running stack."""
    from bots.takeover_bench import supervisor_token

    tutors = accounts.ensure_bot_users(stack.database_url, stack.secret_key, 4)
    labelers = accounts.ensure_bot_users(
        stack.database_url,
        stack.secret_key,
        settings.labelers,
        role=accounts.LABELER_ROLE,
        prefix=accounts.LABELER_PREFIX,
    )
    tutor_ids = accounts.user_ids(stack.database_url, tutors)
    token = supervisor_token(stack.database_url, "experiment-admin", roles=("admin",))
    headers = {"Authorization": f"Bearer {token}"}
    started = time.perf_counter()
    demos, clumsy = _record(stack.root / "storage", settings, [tutor_ids[n] for n in tutors])
    record_s = time.perf_counter() - started
    outcomes = [d.finished["outcome"] for d in demos]
    log(f"recorded {len(demos)} episodes ({outcomes.count('success')} successes)")
    client = redis.Redis.from_url(stack.redis_url)
    try:
        announce(client, demos)
    finally:
        client.close()
    wait_until_registered(stack.url, headers, [d.episode_id for d in demos])
    with httpx.Client(base_url=stack.url, headers=headers, timeout=60.0) as http:
        res = http.put(f"/api/tasks/{settings.task}/label-targets", json=DEFAULT_TARGETS)
        res.raise_for_status()
        credentials = accounts.mint_tokens(
            stack.database_url, labelers, accounts.LABELER_TOKEN_NAME
        )
        started = time.perf_counter()
        reports = asyncio.run(run_labelers(stack.url, credentials, speedup=0.0, seed=settings.seed))
        label_s = time.perf_counter() - started
        labeling = summarize_labelers(reports, wall_s=label_s)
        log(f"labeled in {label_s:.0f} s: {labeling.get('labels')} labels")
        _run_job(http, "rewards", {"task": settings.task})
        facts = _reward_facts(http, settings.task, demos, clumsy)
        log(f"rewards: {facts}")
        dataset = _run_job(http, "velocity_normalization", {"task": settings.task})
    storage = stack.root / "storage"
    return {
        "episodes": len(demos),
        "clumsy_episodes": len(clumsy),
        "successes": outcomes.count("success"),
        "clumsy_successes": sum(
            d.finished["outcome"] == "success" for d in demos if d.episode_id in clumsy
        ),
        "record_seconds": round(record_s, 1),
        "label_seconds": round(label_s, 1),
        "labels": labeling.get("labels"),
        "labeler_errors": labeling.get("errors"),
        "rewards": facts,
        "dataset": storage / dataset["path"],
    }


def _arm_config(arm: str, settings: RewardExperimentSettings, base: Any) -> Any:
    """The TrainConfig of one arm."""
    if arm == "awbc":
        return replace(base, objective="awbc", awbc_beta=settings.awbc_beta)
    if arm == "filter":
        return replace(base, objective="filter", filter_quantile=settings.filter_quantile)
    return replace(base, objective="bc")


def run_reward_experiment(
    work_dir: Path,
    settings: RewardExperimentSettings,
    log: Callable[[str], None] = lambda _m: None,
) -> dict[str, Any]:
    """Run the experiment (module docstring); returns its JSON summary, one row per arm."""
    from sim_fleet.seeds import EVALUATION_SEED_START, evaluation_seeds
    from sim_fleet.tasks import get_task
    from workers.datasets.training_view import load_training_frames
    from workers.evaluate.rollout import rollout
    from workers.evaluate.stats import summarize
    from workers.train.configuration import PolicyConfig, TrainConfig
    from workers.train.runtime import LoadedPolicy
    from workers.train.trainer import train

    stack = PrivateStack(work_dir / "stack", robots=0)
    try:
        stack.start()
        stack.spawn("worker", ["worker", "--concurrency", "1"])
        stack.wait_until_ready()
        built = _label_and_build(stack, settings, log)
    finally:
        stack.stop()
    task = get_task(settings.task)
    seeds = evaluation_seeds(EVALUATION_SEED_START, settings.eval_episodes)
    base = TrainConfig(steps=settings.steps, device=settings.device, seed=settings.seed)  # type: ignore[arg-type]
    rows = []
    for arm in settings.arms:
        config = _arm_config(arm, settings, base)
        frames = load_training_frames(built["dataset"])
        log(f"{arm}: training on {len(frames.episode_ids)} episodes")
        started = time.perf_counter()
        result = train(PolicyConfig(), config, frames, work_dir / f"run-{arm}")
        train_s = time.perf_counter() - started
        policy = LoadedPolicy.load(result.checkpoint_dir, device=settings.device)
        outcomes = rollout(
            policy, settings.task, seeds, robots=settings.eval_robots, executor=policy.make_executor
        )
        summary = summarize(task, outcomes)
        log(f"{arm}: success {summary['success_rate']}")
        rows.append(
            {
                "arm": arm,
                "objective": config.objective,
                "episodes": len(frames.episode_ids),
                "frames": int(frames.episode_index.shape[0]),
                "train_seconds": round(train_s, 1),
                "success_rate": summary["success_rate"],
                "success_ci95": [summary["ci_low"], summary["ci_high"]],
                "subtask_rates": summary["subtask_rates"],
                "median_success_s": summary["median_success_s"],
                "val_loss": result.metrics.get("best_val_loss"),
                "effective_frames": round(float(result.metrics["effective_frames"])),
            }
        )
    return {
        "task": settings.task,
        "settings": asdict(settings),
        **{k: v for k, v in built.items() if k != "dataset"},
        "eval_episodes": len(seeds),
        "success_by_arm": {r["arm"]: r["success_rate"] for r in rows},
        "arms": rows,
    }
