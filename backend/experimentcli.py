"""``dfactory experiment …``: learning experiments that print one JSON object
(docs/experiments.md)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Annotated

import typer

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
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Record demonstrations with bot tutors, build the dataset, train, evaluate."""
    from workers.evaluate.experiment import run_bc_experiment

    def log(message: str) -> None:
        typer.echo(message, err=True)

    with tempfile.TemporaryDirectory(prefix="dfactory-experiment-") as tmp:
        root = work_dir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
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
            log=log,
        )
    typer.echo(json.dumps(summary))
