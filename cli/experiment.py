"""``dfactory experiment …``: learning experiments that print one JSON object
(docs/experiments.md)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Annotated

import typer

from cli.train import CONFIG_HELP, parse_overrides

experiment_app = typer.Typer(
    help="Learning experiments; each prints one JSON object.", no_args_is_help=True
)


@experiment_app.command("bc")
def experiment_bc(
    task: Annotated[str, typer.Option(help="task to learn")] = "pick_place",
    demos: Annotated[int, typer.Option(min=1, help="successful bot demonstrations")] = 100,
    dataset: Annotated[
        Path | None, typer.Option(help="a built dataset folder to reuse instead of recording")
    ] = None,
    selection: Annotated[str, typer.Option(help="vn or uniform (raw-rate baseline)")] = "vn",
    head: Annotated[str, typer.Option(help="chunk or flow")] = "chunk",
    objective: Annotated[str, typer.Option(help="bc, awbc or filter")] = "bc",
    steps: Annotated[int, typer.Option(min=1, help="optimizer steps")] = 2000,
    eval_episodes: Annotated[int, typer.Option(min=1, help="held-out evaluation seeds")] = 100,
    robots: Annotated[int, typer.Option(min=1, help="robots simulated at once")] = 10,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda")] = "auto",
    seed: Annotated[int, typer.Option(help="seeds the bots' styles and the training")] = 0,
    work_dir: Annotated[
        Path | None, typer.Option(help="keep the episodes, dataset and policy here")
    ] = None,
    config: Annotated[list[str] | None, typer.Option("--set", help=CONFIG_HELP)] = None,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Record demonstrations with bot tutors, build the dataset, train, evaluate."""
    from bots.bc_experiment import run_bc_experiment
    from workers.train.configuration import ConfigError

    overrides = parse_overrides(config or [])

    def log(message: str) -> None:
        typer.echo(message, err=True)

    with tempfile.TemporaryDirectory(prefix="dfactory-experiment-") as tmp:
        root = work_dir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        try:
            summary = run_bc_experiment(
                root,
                task=task,
                demos=demos,
                dataset=dataset,
                selection=selection,
                head=head,
                objective=objective,
                steps=steps,
                eval_episodes=eval_episodes,
                robots=robots,
                device=device,
                seed=seed,
                overrides=overrides,
                log=log,
            )
        except ConfigError as exc:
            raise typer.BadParameter(str(exc), param_hint="--set") from exc
    typer.echo(json.dumps(summary))


@experiment_app.command("needs-help")
def experiment_needs_help(
    task: Annotated[
        list[str] | None, typer.Option(help="task to roll out (repeat for several)")
    ] = None,
    baseline: Annotated[
        list[str] | None,
        typer.Option(
            help="labelled source (repeat): expert, expert_<fault>, random; all by default"
        ),
    ] = None,
    policy: Annotated[
        Path | None, typer.Option(help="a trained policy folder to measure as well")
    ] = None,
    episodes: Annotated[int, typer.Option(min=1, help="held-out seeds per source and task")] = 20,
    robots: Annotated[int, typer.Option(min=1, help="robots simulated at once")] = 10,
    uncertainty_threshold: Annotated[
        float, typer.Option(min=0.0, help="policy_unsure threshold on the chunk spread")
    ] = 0.25,
    device: Annotated[str, typer.Option(help="cpu or cuda, for --policy")] = "cpu",
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Recall and false alarms of each needs-help detector on labelled rollouts."""
    import torch

    from sim_fleet.tasks.needs_help import HelpConfig
    from workers.evaluate.help_experiment import BASELINES, run_needs_help_experiment

    torch.set_num_threads(1)
    try:
        summary = run_needs_help_experiment(
            tasks=task or ["pick_place"],
            baselines=baseline or ([] if policy else list(BASELINES)),
            policy_path=policy,
            episodes=episodes,
            robots=robots,
            config=HelpConfig(uncertainty_threshold=uncertainty_threshold),
            device=device,
            log=lambda message: typer.echo(message, err=True),
        )
    except (ValueError, KeyError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(json.dumps(summary))


@experiment_app.command("loop")
def experiment_loop(
    task: Annotated[str, typer.Option(help="task to learn")] = "pick_place",
    demos: Annotated[int, typer.Option(min=1, help="demonstrations of iteration 0")] = 25,
    iterations: Annotated[
        int, typer.Option(min=1, help="deploy → collect → retrain → evaluate rounds")
    ] = 3,
    robots: Annotated[int, typer.Option(min=1, help="fleet robots running the policy")] = 10,
    supervisors: Annotated[int, typer.Option(min=1, help="bot supervisors")] = 2,
    collect_s: Annotated[
        float, typer.Option("--collect-seconds", min=10.0, help="fleet time per iteration [s]")
    ] = 180.0,
    until: Annotated[str, typer.Option(help="a correction drives to: subtask or done")] = (
        "subtask"
    ),
    steps: Annotated[int, typer.Option(min=1, help="optimizer steps per training")] = 2000,
    eval_episodes: Annotated[int, typer.Option(min=1, help="held-out evaluation seeds")] = 50,
    intervention_weight: Annotated[
        float, typer.Option(min=0.0, help="loss weight of the supervisors' frames")
    ] = 3.0,
    autonomous_weight: Annotated[
        float, typer.Option(min=0.0, help="loss weight of the frames the policy drove")
    ] = 0.0,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda")] = "auto",
    seed: Annotated[int, typer.Option(help="seeds the demonstrations and the training")] = 0,
    work_dir: Annotated[
        Path | None, typer.Option(help="keep the episodes, datasets, policies and stack here")
    ] = None,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Deploy, supervise with bots, retrain on demonstrations + corrections, evaluate, repeat."""
    from cli.loop_experiment import LoopSettings, run_loop_experiment

    if until not in ("subtask", "done"):
        raise typer.BadParameter("expected subtask or done", param_hint="--until")
    settings = LoopSettings(
        task=task,
        demos=demos,
        iterations=iterations,
        robots=robots,
        supervisors=supervisors,
        collect_s=collect_s,
        until=until,
        steps=steps,
        eval_episodes=eval_episodes,
        intervention_weight=intervention_weight,
        autonomous_weight=autonomous_weight,
        device=device,
        seed=seed,
    )
    with tempfile.TemporaryDirectory(prefix="dfactory-loop-") as tmp:
        root = work_dir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        summary = run_loop_experiment(
            root, settings, log=lambda message: typer.echo(message, err=True)
        )
    typer.echo(json.dumps(summary))


@experiment_app.command("rewards")
def experiment_rewards(
    task: Annotated[str, typer.Option(help="task to learn")] = "pick_place",
    episodes: Annotated[
        int, typer.Option(min=2, help="demonstrations recorded, successes and failures")
    ] = 120,
    clumsy_share: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="share recorded in a clumsy style")
    ] = 0.5,
    labelers: Annotated[int, typer.Option(min=1, help="bot labelers")] = 4,
    steps: Annotated[int, typer.Option(min=1, help="optimizer steps per arm")] = 2000,
    eval_episodes: Annotated[int, typer.Option(min=1, help="held-out evaluation seeds")] = 100,
    awbc_beta: Annotated[float, typer.Option(min=0.0, help="β of the advantage weights")] = 1.0,
    filter_quantile: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="the R quantile the filter arm keeps")
    ] = 0.5,
    arm: Annotated[
        list[str] | None,
        typer.Option(help="bc, awbc or filter; repeatable (default: all)"),
    ] = None,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda")] = "auto",
    seed: Annotated[int, typer.Option(help="seeds the styles, the labelers and training")] = 0,
    work_dir: Annotated[
        Path | None, typer.Option(help="keep the stack, datasets and policies here")
    ] = None,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Plain vs reward-weighted BC on a mixed-quality set labeled by bot labelers."""
    from bots.reward_experiment import ARMS, RewardExperimentSettings, run_reward_experiment

    try:
        settings = RewardExperimentSettings(
            task=task,
            episodes=episodes,
            clumsy_share=clumsy_share,
            labelers=labelers,
            steps=steps,
            eval_episodes=eval_episodes,
            awbc_beta=awbc_beta,
            filter_quantile=filter_quantile,
            arms=tuple(arm or ARMS),
            device=device,
            seed=seed,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    with tempfile.TemporaryDirectory(prefix="dfactory-rewards-") as tmp:
        root = work_dir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        summary = run_reward_experiment(
            root, settings, log=lambda message: typer.echo(message, err=True)
        )
    typer.echo(json.dumps(summary))
