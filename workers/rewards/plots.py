"""The plots of a reward artifact, as PNGs (matplotlib's Agg canvas, no pyplot state):

- ``reward_distribution.png``: the distribution of R over the task's episodes (DF1 Fig. 10);
- ``value_curves.png``: cumulative progress Σ r_prog over time of up to 25 episodes, spread
  over the range of R, with ▲ at thumbs up and ▼ at thumbs down (DF1 Fig. 13);
- ``episode_track.png``: one episode's r_prog and r over time (DF1 Fig. 12), the episode
  nearest the median R, preferring one with thumbs;
- ``rating_ladder.png``: the episodes ordered by rating, each score with its 95 % interval.

Each function takes plain arrays and writes one file; an empty input draws an empty chart
that says so, so every artifact has every plot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MAX_CURVES = 25
MAX_LADDER = 200
_DPI = 100


@dataclass(frozen=True)
class Curve:
    """One episode's track and thumbs: times t_s (T,) [s], r_prog (T,), r (T,), thumbs
    [(t_s, up)]."""

    episode_id: str
    reward: float
    t_s: np.ndarray
    r_prog: np.ndarray
    r: np.ndarray
    thumbs: Sequence[tuple[float, bool]]


def _figure(width: float, height: float) -> tuple[Any, Any]:
    # Imported here: matplotlib is heavy and only the plotting step needs it.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=_DPI)
    FigureCanvasAgg(figure)
    return figure, figure.subplots()


def _empty(axes: Any, what: str) -> None:
    axes.text(0.5, 0.5, what, ha="center", va="center", transform=axes.transAxes)


def reward_distribution_png(path: Path, rewards: Sequence[float], *, title: str) -> None:
    """Histogram of R in [0, 10] (bins of 0.5), with its mean and median."""
    figure, axes = _figure(7.0, 4.0)
    values = np.asarray(rewards, dtype=np.float64)
    if values.size:
        axes.hist(values, bins=np.arange(0.0, 10.5, 0.5), color="tab:blue", alpha=0.8)
        axes.axvline(float(values.mean()), color="black", lw=1.0, label=f"mean {values.mean():.2f}")
        median = float(np.median(values))
        axes.axvline(median, color="tab:red", lw=1.0, ls="--", label=f"median {median:.2f}")
        axes.legend(fontsize=8)
    else:
        _empty(axes, "no episode has a reward")
    axes.set_xlim(0.0, 10.0)
    axes.set_xlabel("terminal reward R")
    axes.set_ylabel("episodes")
    axes.set_title(f"{title}: R of {values.size} episodes", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, format="png")


def pick_curves(curves: Sequence[Curve], limit: int = MAX_CURVES) -> list[Curve]:
    """Up to ``limit`` curves spread evenly over the range of R (all of them when fewer)."""
    ordered = sorted(curves, key=lambda c: (c.reward, c.episode_id))
    if len(ordered) <= limit:
        return ordered
    keep = np.linspace(0, len(ordered) - 1, limit).round().astype(int)
    return [ordered[i] for i in dict.fromkeys(keep.tolist())]


def value_curves_png(path: Path, curves: Sequence[Curve], *, title: str) -> None:
    """Cumulative progress of up to 25 episodes over time, ▲/▼ at thumbs."""
    figure, axes = _figure(9.0, 5.0)
    shown = pick_curves(curves)
    if not shown:
        _empty(axes, "no episode has a reward track")
    colors = _colors(len(shown))
    for curve, color in zip(shown, colors, strict=True):
        value = np.cumsum(curve.r_prog)
        axes.plot(curve.t_s, value, color=color, lw=1.0)
        for t, up in curve.thumbs:
            y = float(np.interp(t, curve.t_s, value))
            axes.plot(
                [t], [y], marker="^" if up else "v", color="tab:green" if up else "tab:red", ms=6
            )
    axes.set_xlabel("episode time [s]")
    axes.set_ylabel("progress Σ r_prog (ends at R)")
    axes.set_ylim(bottom=0.0)
    axes.set_title(f"{title}: value curves of {len(shown)} episodes (▲ up, ▼ down)", fontsize=10)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, format="png")


def pick_episode(curves: Sequence[Curve]) -> Curve | None:
    """The episode nearest the median R, among those with thumbs when any has some."""
    if not curves:
        return None
    pool = [c for c in curves if c.thumbs] or list(curves)
    median = float(np.median([c.reward for c in pool]))
    return min(pool, key=lambda c: (abs(c.reward - median), c.episode_id))


def episode_track_png(path: Path, curve: Curve | None, *, title: str) -> None:
    """One episode's r_prog (top) and r (bottom) over time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(9.0, 5.5), dpi=_DPI)
    FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1, sharex=True)
    if curve is None:
        _empty(top, "no episode has a reward track")
    else:
        top.plot(curve.t_s, curve.r_prog, color="tab:blue", lw=1.0)
        bottom.plot(curve.t_s, curve.r, color="tab:purple", lw=1.0)
        for t, up in curve.thumbs:
            for axes in (top, bottom):
                axes.axvline(t, color="tab:green" if up else "tab:red", lw=0.8, ls=":")
        figure.suptitle(
            f"{title}: episode {curve.episode_id}, R = {curve.reward:.2f}, "
            f"{curve.t_s.shape[0]} frames",
            fontsize=10,
        )
    top.set_ylabel("r_prog (sums to R)")
    bottom.set_ylabel("r = r_prog − 10/T (+R at T)")
    bottom.set_xlabel("episode time [s]")
    for axes in (top, bottom):
        axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, format="png")


def rating_ladder_png(
    path: Path, score: Sequence[float], low: Sequence[float], high: Sequence[float], *, title: str
) -> None:
    """Episodes by rating (highest first) with their scores' 95 % intervals; at most
    `MAX_LADDER`, thinned evenly."""
    figure, axes = _figure(9.0, 4.5)
    mid = np.asarray(score, dtype=np.float64)
    lo = np.asarray(low, dtype=np.float64)
    hi = np.asarray(high, dtype=np.float64)
    order = np.argsort(-mid, kind="stable")
    if order.size > MAX_LADDER:
        order = order[np.linspace(0, order.size - 1, MAX_LADDER).round().astype(int)]
    if order.size:
        x = np.arange(1, order.size + 1)
        axes.errorbar(
            x,
            mid[order],
            yerr=[mid[order] - lo[order], hi[order] - mid[order]],
            fmt="o",
            ms=3,
            lw=0.8,
            color="tab:blue",
            ecolor="tab:gray",
        )
    else:
        _empty(axes, "no episode is rated")
    axes.set_ylim(0.0, 10.0)
    axes.set_xlabel("episodes, highest rating first")
    axes.set_ylabel("rating score 10·σ(μ) (95 % interval)")
    axes.set_title(f"{title}: rating ladder of {mid.size} episodes", fontsize=10)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, format="png")


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.9, max(n, 1))][:n]
