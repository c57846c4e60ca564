"""``dfactory experiment loop``: the factory's loop, unattended, for a few iterations.

Iteration 0 records ``demos`` bot-tutor demonstrations in process, builds their VN dataset,
trains a policy and evaluates it on held-out seeds. Each later iteration registers the
newest policy with a private stack (Redis, the API, one fleet shard, one ``dfactory pilot``
runner) through the public API, deploys it on every robot, and lets ``dfactory
bot-supervisor`` answer the needs-help alerts for ``collect_s`` seconds of fleet time: the
robots run policy episodes and the bots correct the stuck ones with the scripted expert
(supervised episodes). It then undeploys, adds the supervised episodes to the
demonstrations (DAgger: the supervisor's segments weigh ``intervention_weight``, the frames
the policy drove ``autonomous_weight``), retrains from scratch and evaluates on the same
held-out seeds. Success per iteration shows whether corrections compound (DF1 §4.1).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import httpx

from bots.bench import PrivateStack
from bots.takeover_bench import start_pilot, supervisor_token

# Episodes still recording this long after the undeploy count as lost [s].
SETTLE_TIMEOUT_S = 60.0
# The runner must drive the deployed robots within this long [s].
DRIVEN_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class LoopSettings:
    """One loop experiment.

    demos: successful bot demonstrations of iteration 0.
    iterations: deploy → collect → retrain → evaluate rounds after iteration 0.
    robots: fleet robots running the policy; supervisors: bot supervisors answering alerts.
    collect_s: fleet time per iteration in [s].
    until: what a bot correction drives to, "subtask" (the next one) or "done".
    steps: optimizer steps per training run; eval_episodes: held-out seeds per evaluation.
    intervention_weight / autonomous_weight: loss weights of the supervisor-driven and the
        policy-driven frames of supervised episodes (demonstrations weigh 1).
    """

    task: str = "pick_place"
    demos: int = 25
    iterations: int = 3
    robots: int = 10
    supervisors: int = 2
    collect_s: float = 180.0
    until: str = "subtask"
    steps: int = 2000
    eval_episodes: int = 50
    eval_robots: int = 10
    intervention_weight: float = 3.0
    autonomous_weight: float = 0.0
    device: str = "auto"
    seed: int = 0


def _fleet_facts(database_url: str, policy_id: str) -> dict[str, Any]:
    """What the registry holds about one deployment's episodes, alerts and interventions."""
    from sqlalchemy import func, select

    from backend.db import make_engine, make_session_factory, session_scope
    from backend.episodes.models import Episode
    from backend.supervision.models import Alarm, Intervention

    engine = make_engine(database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            rows = db.execute(
                select(
                    Episode.id, Episode.mode, Episode.status, Episode.outcome, Episode.file_path
                ).where(Episode.policy_id == policy_id)
            ).all()
            ids = [r.id for r in rows]
            alarms = (
                db.scalar(select(func.count()).select_from(Alarm).where(Alarm.episode_id.in_(ids)))
                if ids
                else 0
            )
            interventions = (
                db.scalar(
                    select(func.count())
                    .select_from(Intervention)
                    .where(Intervention.episode_id.in_(ids))
                )
                if ids
                else 0
            )
    finally:
        engine.dispose()
    return {"rows": rows, "alarms": int(alarms or 0), "interventions": int(interventions or 0)}


class _Fleet:
    """The private stack with its policy runner and the API calls the loop makes."""

    def __init__(self, root: Path, robots: int) -> None:
        self.stack = PrivateStack(root, robots=robots)
        self.token = ""
        self.storage = root / "storage"

    def start(self) -> None:
        self.stack.start()
        self.stack.wait_until_ready()
        self.token = supervisor_token(
            self.stack.database_url, "loop-admin", roles=("admin", "supervisor")
        )
        start_pilot(self.stack)

    def stop(self) -> None:
        self.stack.stop()

    def client(self) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.token}"}
        return httpx.Client(base_url=self.stack.url, headers=headers, timeout=60.0)

    def register(self, folder: Path, name: str) -> str:
        from cli.train import upload

        return str(upload(self.stack.url, self.token, folder, name=name, dataset_id=None)["id"])

    def deploy(self, policy_id: str, robots: int) -> list[str]:
        with self.client() as client:
            res = client.post(f"/api/policies/{policy_id}/deploy", json={"count": robots})
            res.raise_for_status()
            ids: list[str] = res.json()["robots"]
            deadline = time.monotonic() + DRIVEN_TIMEOUT_S
            while time.monotonic() < deadline:
                items = client.get("/api/deployments").json()["items"]
                if all(d["runner"] for d in items if d["robot_id"] in ids):
                    return ids
                time.sleep(0.5)
        raise RuntimeError(f"the policy runner did not drive the robots: {self.stack.log('api')}")

    def undeploy(self, ids: list[str]) -> None:
        with self.client() as client:
            client.post("/api/deployments/undeploy", json={"robots": ids}).raise_for_status()

    def supervise(self, settings: LoopSettings) -> dict[str, Any]:
        """Run the bot supervisors for the collection window; their JSON summary."""
        command = [
            sys.executable,
            "-m",
            "cli",
            "bot-supervisor",
            "--url",
            self.stack.url,
            "--supervisors",
            str(settings.supervisors),
            "--duration",
            str(settings.collect_s),
            "--until",
            settings.until,
            "--json",
        ]
        done = subprocess.run(
            command,
            env=self.stack.env(),
            capture_output=True,
            timeout=settings.collect_s + 300,
            check=False,
        )
        lines = done.stdout.decode().strip().splitlines()
        if not lines:  # exit 1 with a summary only means some bots met errors
            raise RuntimeError(f"bot-supervisor failed: {done.stderr.decode()[-2000:]}")
        summary: dict[str, Any] = json.loads(lines[-1])
        return summary

    def settled(self, policy_id: str) -> dict[str, Any]:
        """The registry's facts once no episode of the policy is still recording."""
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        while True:
            facts = _fleet_facts(self.stack.database_url, policy_id)
            recording = [r for r in facts["rows"] if r.status == "recording"]
            if not recording or time.monotonic() > deadline:
                facts["still_recording"] = len(recording)
                return facts
            time.sleep(0.5)


def _round(value: float | None, digits: int = 3) -> float | None:
    return None if value is None else round(value, digits)


def run_loop_experiment(
    work_dir: Path,
    settings: LoopSettings,
    log: Callable[[str], None] = lambda _m: None,
) -> dict[str, Any]:
    """Run the loop (module docstring); returns the JSON summary with one row per iteration."""
    from bots.bc_experiment import record_demonstrations
    from sim_fleet.seeds import EVALUATION_SEED_START, evaluation_seeds
    from sim_fleet.tasks import get_task
    from workers.datasets.training_view import load_training_frames
    from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
    from workers.evaluate.rollout import rollout
    from workers.evaluate.stats import summarize
    from workers.train.configuration import PolicyConfig, TrainConfig
    from workers.train.runtime import LoadedPolicy
    from workers.train.trainer import train
    from workers.vn import VNParams

    task = get_task(settings.task)
    seeds = evaluation_seeds(EVALUATION_SEED_START, settings.eval_episodes)
    train_config = TrainConfig(
        steps=settings.steps,
        device=settings.device,  # type: ignore[arg-type]
        seed=settings.seed,
        intervention_weight=settings.intervention_weight,
        autonomous_weight=settings.autonomous_weight,
    )
    demos, facts = record_demonstrations(
        work_dir, settings.task, settings.demos, seed=settings.seed, log=log
    )
    corrections: list[EpisodeSource] = []
    rows: list[dict[str, Any]] = []

    def fit(iteration: int) -> tuple[Path, dict[str, Any]]:
        out = work_dir / f"dataset-{iteration}"
        out.mkdir(parents=True)
        build_vn_dataset(
            [*demos, *corrections],
            VNParams(),
            out,
            name=f"{settings.task} loop {iteration}",
            task=settings.task,
            dataset_id=f"loop-{iteration}",
            subtasks=task.subtasks,
        )
        frames = load_training_frames(out)
        log(f"iteration {iteration}: training on {len(frames.episode_ids)} episodes")
        started = time.perf_counter()
        result = train(PolicyConfig(), train_config, frames, work_dir / f"run-{iteration}")
        train_s = time.perf_counter() - started
        policy = LoadedPolicy.load(result.checkpoint_dir, device=settings.device)
        log(f"iteration {iteration}: evaluating on {len(seeds)} held-out seeds")
        outcomes = rollout(
            policy,
            settings.task,
            seeds,
            robots=settings.eval_robots,
            executor=policy.make_executor,
        )
        summary = summarize(task, outcomes)
        row = {
            "iteration": iteration,
            "demonstrations": len(demos),
            "corrections": len(corrections),
            "dataset_frames": int(frames.episode_index.shape[0]),
            "correction_weight_share": result.metrics.get("correction_weight_share"),
            "train_seconds": round(train_s, 1),
            "success_rate": summary["success_rate"],
            "success_ci95": [summary["ci_low"], summary["ci_high"]],
            "subtask_rates": summary["subtask_rates"],
        }
        log(f"iteration {iteration}: success {summary['success_rate']}")
        return Path(result.checkpoint_dir), row

    policy_dir, row = fit(0)
    rows.append(row)
    fleet = _Fleet(work_dir / "stack", settings.robots)
    try:
        fleet.start()
        for iteration in range(1, settings.iterations + 1):
            policy_id = fleet.register(policy_dir, f"loop iteration {iteration - 1}")
            ids = fleet.deploy(policy_id, settings.robots)
            log(f"iteration {iteration}: collecting for {settings.collect_s:.0f} s")
            bots = fleet.supervise(settings)
            fleet.undeploy(ids)
            found = fleet.settled(policy_id)
            episodes = found["rows"]
            supervised = [r for r in episodes if r.mode == "supervised" and r.file_path]
            corrections.extend(EpisodeSource(r.id, fleet.storage / r.file_path) for r in supervised)
            robot_hours = settings.robots * settings.collect_s / 3600.0
            fleet_hours = settings.collect_s / 3600.0
            finished = [r for r in episodes if r.outcome in ("success", "failure")]
            collected = {
                "fleet_episodes": len(episodes),
                "fleet_success_rate": _round(
                    sum(r.outcome == "success" for r in finished) / len(finished)
                    if finished
                    else None
                ),
                "supervised_episodes": len(supervised),
                "alerts": found["alarms"],
                "interventions": found["interventions"],
                "interventions_per_robot_hour": round(found["interventions"] / robot_hours, 1),
                "edge_cases_per_fleet_hour": round(found["alarms"] / fleet_hours, 1),
                "edge_cases_per_robot_hour": round(found["alarms"] / robot_hours, 1),
                "episodes_still_recording": found["still_recording"],
                "bot_supervisors": {
                    k: bots.get(k)
                    for k in (
                        "takeovers",
                        "refused",
                        "corrections_resumed",
                        "corrections_ended",
                        "errors",
                    )
                },
            }
            policy_dir, row = fit(iteration)
            rows.append({**row, "collected_with_previous_policy": collected})
    finally:
        fleet.stop()
    return {
        "task": settings.task,
        "settings": asdict(settings),
        "demonstrations_recorded": facts.get("demos_recorded"),
        "success_per_iteration": [r["success_rate"] for r in rows],
        "iterations": rows,
    }
