"""Checkpoint folders, written atomically: built in a staging folder, fsynced, renamed.

Two kinds:

- resumable training states, ``{out}/checkpoints/step_{step:08d}/state.pt`` (model,
  optimizer, scheduler, RNG states, step, loss history): a new one is complete before the
  previous one is removed, so a crash at any moment leaves the last complete one readable;
- the policy folder a run ends with (``{out}/policy``, published by the job under
  ``artifacts/policies/{policy_id}/``)::

      model.safetensors   the weights (model.pt when safetensors is not installed)
      config.json         format, both configs, the feature layout, the dataset, versions
      stats.json          the dataset statistics the features were normalized with
      metrics.json        final losses, steps, timings, per-epoch history
      loss.png            train and validation loss per epoch

`read_policy` loads the weights and config.json back (used by `runtime.LoadedPolicy`).
"""

from __future__ import annotations

import json
import shutil
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from workers.datasets.publish import make_durable, publish_dir
from workers.train.plots import loss_png

FORMAT = "dfactory.policy/1"
CHECKPOINTS = "checkpoints"
STATE_FILE = "state.pt"
STAGING_PREFIX = ".staging-"

try:  # safetensors is a declared dependency; model.pt keeps old installs working.
    import safetensors.torch as _safetensors
except ImportError:  # pragma: no cover - depends on the install
    _safetensors = None


class CheckpointError(Exception):
    """A policy folder is missing a file or has an unknown format (named in the message)."""


def _write_json(path: Path, value: Any) -> None:
    path.write_text(json.dumps(value, indent=1, allow_nan=False))


def write_folder_atomically(final: Path, fill: Callable[[Path], None]) -> Path:
    """Create ``final`` with the files ``fill(staging)`` writes, all or nothing.

    The staging folder sits next to ``final``; every file and the folder are fsynced before
    the rename, and an existing ``final`` is replaced. Returns ``final``.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = final.with_name(f"{STAGING_PREFIX}{final.name}-{uuid.uuid4().hex[:8]}")
    staging.mkdir()
    try:
        fill(staging)
        make_durable(staging)
        publish_dir(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return final


# ---------------------------------------------------------------------------- training state


def _step_dir(out_dir: Path, step: int) -> Path:
    return out_dir / CHECKPOINTS / f"step_{step:08d}"


def save_training_state(out_dir: Path, step: int, state: Mapping[str, Any]) -> Path:
    """Write the resumable state after ``step`` steps, then drop older states."""
    final = _step_dir(out_dir, step)
    write_folder_atomically(final, lambda d: torch.save(dict(state), d / STATE_FILE))
    root = out_dir / CHECKPOINTS
    for old in root.iterdir():
        if old != final and (old.name.startswith("step_") or old.name.startswith(".")):
            shutil.rmtree(old, ignore_errors=True)
    return final


def remove_training_states(out_dir: Path) -> None:
    """Remove every training state under ``out_dir`` (a fresh start)."""
    shutil.rmtree(out_dir / CHECKPOINTS, ignore_errors=True)


def latest_training_state(out_dir: Path, device: torch.device) -> dict[str, Any] | None:
    """The newest complete training state under ``out_dir`` (None when there is none).

    Staging leftovers of a crashed write are ignored; an unreadable newest state falls back
    to the one before it.
    """
    root = out_dir / CHECKPOINTS
    if not root.is_dir():
        return None
    for folder in sorted((p for p in root.glob("step_*") if p.is_dir()), reverse=True):
        try:
            state: dict[str, Any] = torch.load(
                folder / STATE_FILE, map_location=device, weights_only=True
            )
        except (OSError, RuntimeError, EOFError):
            continue
        return state
    return None


# ---------------------------------------------------------------------------- policy folder


def model_file_name() -> str:
    return "model.safetensors" if _safetensors is not None else "model.pt"


def write_policy(
    final: Path,
    model: nn.Module,
    config: Mapping[str, Any],
    stats: Mapping[str, Any],
    metrics: Mapping[str, Any],
    history: list[dict[str, Any]],
    title: str,
) -> Path:
    """Publish the policy folder at ``final`` (see the module docstring); returns it."""
    weights = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    name = model_file_name()

    def fill(folder: Path) -> None:
        if _safetensors is not None:
            _safetensors.save_file(weights, str(folder / name), metadata={"format": FORMAT})
        else:  # pragma: no cover - depends on the install
            torch.save(weights, folder / name)
        _write_json(folder / "config.json", {"format": FORMAT, "model_file": name, **config})
        _write_json(folder / "stats.json", stats)
        _write_json(folder / "metrics.json", {**metrics, "history": history})
        loss_png(folder / "loss.png", history, title)

    return write_folder_atomically(final, fill)


def read_policy(
    folder: Path, device: torch.device
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(weights, config.json) of a policy folder.

    Raises CheckpointError naming the missing file or the unknown format.
    """
    config_path = folder / "config.json"
    if not config_path.is_file():
        raise CheckpointError(f"{folder} has no config.json; is it a policy folder?")
    config: dict[str, Any] = json.loads(config_path.read_text())
    if config.get("format") != FORMAT:
        raise CheckpointError(f"{config_path}: format {config.get('format')!r}, expected {FORMAT}")
    weights_path = folder / str(config.get("model_file", model_file_name()))
    if not weights_path.is_file():
        raise CheckpointError(f"{folder} has no {weights_path.name}")
    if weights_path.suffix == ".safetensors":
        if _safetensors is None:  # pragma: no cover - depends on the install
            raise CheckpointError(f"{weights_path.name} needs the safetensors package")
        weights = _safetensors.load_file(str(weights_path), device=str(device))
    else:
        weights = torch.load(weights_path, map_location=device, weights_only=True)
    return weights, config
