"""The loss curve of a training run as a PNG (matplotlib, Agg backend, no display)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def loss_png(path: Path, history: Sequence[Mapping[str, Any]], title: str) -> None:
    """Train and validation loss per epoch, log scale, written to ``path``.

    history: one record per epoch with ``epoch``, ``train_loss`` and ``val_loss`` (None
    when there is no validation split).
    """
    # Imported here: matplotlib is heavy and only the final checkpoint needs it. Figure +
    # an Agg canvas never touch pyplot's global state or a display.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 3.6), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    epochs = [int(h["epoch"]) for h in history]
    train = [float(h["train_loss"]) for h in history]
    axes.plot(epochs, train, color="#1f77b4", lw=1.5, label="train")
    val = [(e, h["val_loss"]) for e, h in zip(epochs, history, strict=True)]
    val = [(e, float(v)) for e, v in val if v is not None]
    if val:
        axes.plot(*zip(*val, strict=True), color="#d62728", lw=1.5, label="validation")
    if all(v > 0 for v in train + [v for _, v in val]) and train:
        axes.set_yscale("log")
    axes.set_xlabel("epoch")
    axes.set_ylabel("loss")
    axes.set_title(title, fontsize=10)
    axes.grid(alpha=0.3)
    axes.legend(loc="upper right")
    figure.tight_layout()
    figure.savefig(path, format="png")
