"""The dataset report: per-episode perceived-speed distributions before and after VN.

Like DF1's Figure 7: one box per episode (quartiles, median, whiskers at the 5th and 95th
percentiles) of the speed a policy perceives between consecutive training frames (moving
steps only), under plain uniform downsampling (top) and under velocity normalization
(bottom), on one shared axis; episodes sorted by their baseline median, so the spread that
VN removes shows at a glance. Boxes are drawn as a few vectorized collections, not one
artist per element, which keeps the figure cheap for hundreds of episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

# Boxes beyond this are thinned to an even subset so the figure stays readable.
MAX_EPISODES_SHOWN = 80
_PERCENTILES = (5.0, 25.0, 50.0, 75.0, 95.0)


def box_statistics(speeds: Sequence[np.ndarray]) -> np.ndarray:
    """(E, 5) 5th, 25th, 50th, 75th and 95th percentiles per episode (nan when empty)."""
    rows = [np.percentile(s, _PERCENTILES) if s.size else np.full(5, np.nan) for s in speeds]
    return np.array(rows).reshape(-1, 5)


def _draw_boxes(axes: Any, stats: np.ndarray, color: str) -> None:
    x = np.arange(1, stats.shape[0] + 1)
    p5, p25, p50, p75, p95 = stats.T
    axes.vlines(x, p5, p95, color=color, lw=0.8)
    axes.bar(x, p75 - p25, bottom=p25, width=0.6, color=color, alpha=0.35, edgecolor=color)
    axes.hlines(p50, x - 0.3, x + 0.3, color="black", lw=1.0)


def speed_report_png(
    path: Path,
    baseline_speeds: Sequence[np.ndarray],
    vn_speeds: Sequence[np.ndarray],
    *,
    title: str,
    lower_breakpoint_m_s: float,
    rate_hz: float,
    summary: str = "",
) -> list[int]:
    """Draw the figure to ``path`` (PNG). Speeds are per episode, in [m/s].

    Returns the indices of the episodes shown (all of them up to `MAX_EPISODES_SHOWN`).
    """
    # Imported here: matplotlib is heavy and only this step needs it. Figure + Agg canvas
    # keeps clear of pyplot's global state, so this is safe in any worker thread.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    baseline = box_statistics(baseline_speeds)
    normalized = box_statistics(vn_speeds)
    order = [int(i) for i in np.argsort(np.nan_to_num(baseline[:, 2], nan=np.inf))]
    if len(order) > MAX_EPISODES_SHOWN:
        keep = np.linspace(0, len(order) - 1, MAX_EPISODES_SHOWN).round().astype(int)
        order = [order[i] for i in keep]

    figure = Figure(figsize=(max(9.0, 0.12 * len(order) + 2.5), 7.0), dpi=100)
    FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1, sharex=True, sharey=True)
    panels = (
        (top, baseline, "tab:blue", f"uniform downsampling to {rate_hz:g} Hz"),
        (bottom, normalized, "tab:green", f"velocity normalization to {rate_hz:g} Hz"),
    )
    for axes, stats, color, label in panels:
        _draw_boxes(axes, stats[order], color)
        axes.axhline(lower_breakpoint_m_s, color="tab:red", lw=0.8, ls="--", label="task median m")
        axes.set_ylabel("perceived speed [m/s]")
        axes.set_title(label, fontsize=10)
        axes.grid(axis="y", alpha=0.3)
    top.legend(loc="upper left", fontsize=8)
    bottom.set_xlabel("episode (sorted by baseline median speed)")
    bottom.set_xticks(range(1, len(order) + 1), [str(i) for i in order], fontsize=6, rotation=90)
    bottom.set_xlim(0.3, len(order) + 0.7)
    figure.suptitle(f"{title}\n{summary}" if summary else title, fontsize=10)
    figure.subplots_adjust(left=0.08, right=0.98, top=0.84, bottom=0.11, hspace=0.25)
    figure.savefig(path, format="png")
    return order
