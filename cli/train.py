"""``dfactory train``: the train job's trainer outside Celery, on this machine's CPU or GPU.

The dataset is a dataset folder (frames.parquet, stats.json, manifest.json…) or the id of a
dataset in this installation's registry (read from its storage dir). The run checkpoints
under ``--out``; the same command again resumes from the last checkpoint (``--no-resume``
starts over). With ``--url`` and ``--token`` the finished policy folder is uploaded to that
API (``POST /api/policies``) and shows in its registry like one a train job made.
"""

from __future__ import annotations

import io
import json
import sys
import tarfile
from pathlib import Path
from typing import Annotated, Any

import typer

CONFIG_HELP = "another PolicyConfig/TrainConfig field, as KEY=VALUE (JSON value); repeatable"


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["lr=3e-4", "use_subtask=true"]`` → ``{"lr": 0.0003, "use_subtask": True}``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise typer.BadParameter(f"expected KEY=VALUE, got {item!r}", param_hint="--set")
        out[key.strip()] = _value(value.strip())
    return out


def resolve_dataset(dataset: str) -> tuple[Path, str | None]:
    """The dataset folder, and its registry id when it was given by id."""
    folder = Path(dataset).expanduser()
    if folder.is_dir():
        return folder, None
    from backend.config import get_settings
    from backend.datasets.models import Dataset
    from backend.db import make_engine, make_session_factory

    settings = get_settings()
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as db:
            row = db.get(Dataset, dataset)
            if row is None:
                raise typer.BadParameter(
                    f"{dataset!r} is neither a dataset folder nor a dataset id in "
                    f"{settings.database_url}",
                    param_hint="--dataset",
                )
            return settings.storage_dir / row.path, row.id
    finally:
        engine.dispose()


def tar_folder(folder: Path) -> bytes:
    """The files of a policy folder as an uncompressed tar (flat)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        for path in sorted(folder.iterdir()):
            if path.is_file():
                tar.add(path, arcname=path.name)
    return buffer.getvalue()


def upload(
    url: str, token: str, folder: Path, *, name: str | None, dataset_id: str | None
) -> dict[str, Any]:
    """Register the policy folder with the API at ``url``; returns the policy's body.

    Raises typer.Exit(1) with the API's message when it refuses."""
    import httpx

    params = {k: v for k, v in {"name": name, "dataset_id": dataset_id}.items() if v}
    response = httpx.post(
        f"{url.rstrip('/')}/api/policies",
        params=params,
        content=tar_folder(folder),
        headers={"Authorization": f"Bearer {token}", "Content-Type": "application/x-tar"},
        timeout=300,
    )
    if response.status_code != 201:
        try:
            message = response.json()["error"]["message"]
        except (ValueError, KeyError, TypeError):
            message = response.text[:500]
        typer.echo(
            f"error: the API refused the policy ({response.status_code}): {message}", err=True
        )
        raise typer.Exit(1)
    body: dict[str, Any] = response.json()
    return body


def train_command(
    dataset: Annotated[str, typer.Option(help="a dataset folder, or a dataset id")],
    head: Annotated[str, typer.Option(help="chunk or flow")] = "chunk",
    objective: Annotated[str, typer.Option(help="bc, awbc or filter")] = "bc",
    steps: Annotated[int, typer.Option(help="optimizer steps")] = 2000,
    batch_size: Annotated[int, typer.Option(help="frames per step")] = 256,
    device: Annotated[str, typer.Option(help="auto (CUDA when available), cpu or cuda")] = "auto",
    out: Annotated[
        Path, typer.Option(help="run folder: checkpoints, and the policy in out/policy")
    ] = Path("policy-run"),
    resume: Annotated[bool, typer.Option(help="continue from out's last checkpoint")] = True,
    config: Annotated[list[str] | None, typer.Option("--set", help=CONFIG_HELP)] = None,
    name: Annotated[str | None, typer.Option(help="the policy's name in the registry")] = None,
    url: Annotated[str | None, typer.Option(help="register the result with this API")] = None,
    token: Annotated[
        str | None, typer.Option(envvar="DFACTORY_TOKEN", help="an admin's API token")
    ] = None,
    json_output: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Train a policy on a dataset here (CPU or GPU), optionally registering it with an API."""
    from backend.policies.training import build_configs
    from kit.errors import InvalidInput

    if url and not token:
        raise typer.BadParameter("--url needs --token (or DFACTORY_TOKEN)", param_hint="--token")
    fields = {
        **parse_overrides(config or []),
        "head": head,
        "objective": objective,
        "steps": steps,
        "batch_size": batch_size,
        "device": device,
    }
    try:
        policy_config, train_config = build_configs(fields)
    except InvalidInput as exc:
        typer.echo(f"error: {exc.message.replace('params.', '')}", err=True)
        raise typer.Exit(2) from None
    folder, dataset_id = resolve_dataset(dataset)

    from workers.datasets.training_view import load_training_frames
    from workers.train import trainer

    frames = load_training_frames(folder)
    stopping = False

    def progress(record: trainer.TrainProgress) -> None:
        val = "-" if record.val_loss is None else f"{record.val_loss:.4g}"
        typer.echo(
            f"step {record.step}/{record.steps}  epoch {record.epoch}  "
            f"train {record.train_loss:.4g}  val {val}  {record.samples_per_s:.0f} frames/s",
            err=True,
        )

    def should_stop() -> bool:
        return stopping

    try:
        result = trainer.train(
            policy_config,
            train_config,
            frames,
            out,
            progress=progress,
            should_stop=should_stop,
            resume=resume,
        )
    except KeyboardInterrupt:
        typer.echo(f"stopped; run the same command again to resume from {out}", err=True)
        raise typer.Exit(130) from None
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    summary: dict[str, Any] = {
        "policy_dir": str(result.checkpoint_dir),
        "steps": result.steps_done,
        "resumed_from_step": result.resumed_from_step,
        "metrics": {k: v for k, v in result.metrics.items() if k != "val_episode_ids"},
    }
    if url and token:
        registered = upload(
            url, token, Path(result.checkpoint_dir), name=name, dataset_id=dataset_id
        )
        summary.update(policy_id=registered["id"], url=f"{url.rstrip('/')}/policies")
    if json_output:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        typer.echo(f"policy: {summary['policy_dir']} ({result.steps_done} steps)")
        if "policy_id" in summary:
            typer.echo(f"registered as {summary['policy_id']}")
