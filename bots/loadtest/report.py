"""The load test's report: ``loadtest.json`` and one self-contained ``loadtest.html``.

The HTML page embeds its plots as base64 PNGs (matplotlib's Agg canvas, no pyplot state)
and uses no script, stylesheet or font from elsewhere, so it can be mailed or attached to
an issue as it is:

- REST latency over time: p50 and p99 of the clients' requests per time bin [ms];
- throughput: episodes ended and labels made per minute, per time bin;
- errors over time: failed requests per time bin (bot errors carry no time and are
  counted in the table only);
- CPU per process: the cores each stack process used, sampled every few seconds.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bots.loadtest.ledger import Ledger, percentile, rate_per_minute
from bots.loadtest.stored import PlatformTimes

__all__ = ["bin_width_s", "build_series", "stack_line", "write_report"]

_DPI = 90
# The headline numbers shown first in the table, in this order.
HEADLINE = (
    "ledger_match",
    "database",
    "database_version",
    "api_replicas",
    "shards",
    "episodes_recorded",
    "episodes_stored",
    "episodes_lost",
    "labels_sent",
    "labels_stored",
    "labels_lost",
    "interventions_made",
    "interventions_stored",
    "jobs_submitted",
    "jobs_succeeded",
    "jobs_duplicated",
    "errors",
    "teleop_latency_p50_ms",
    "teleop_latency_p99_ms",
    "rest_latency_p50_ms",
    "rest_latency_p99_ms",
    "episodes_per_min",
    "labels_per_min",
)


def bin_width_s(duration_s: float) -> float:
    """Time bins of the plots: about 20 over the run, 5 s to 60 s each."""
    return float(min(60.0, max(5.0, round(duration_s / 20.0))))


def build_series(
    ledger: Ledger,
    times: PlatformTimes,
    cpu_series: dict[str, list[tuple[float, float]]],
    duration_s: float,
) -> dict[str, Any]:
    """The plotted series, binned over [0, duration_s) [s] (JSON-ready)."""
    bin_s = bin_width_s(duration_s)
    bins = max(1, int(np.ceil(duration_s / bin_s)))
    binned: list[list[float]] = [[] for _ in range(bins)]
    failed = np.zeros(bins)
    for request in ledger.requests:
        k = int(request.t_s // bin_s)
        if 0 <= k < bins:
            if request.ok:
                binned[k].append(request.ms)
            else:
                failed[k] += 1
    return {
        "bin_s": bin_s,
        "t_s": [k * bin_s for k in range(bins)],
        "rest_p50_ms": [percentile(v, 50) for v in binned],
        "rest_p99_ms": [percentile(v, 99) for v in binned],
        "episodes_per_min": rate_per_minute(times.episodes_ended_s, duration_s, bin_s),
        "labels_per_min": rate_per_minute(times.labels_made_s, duration_s, bin_s),
        "failed_requests": [int(f) for f in failed],
        "cpu_cores": {name: [list(p) for p in points] for name, points in cpu_series.items()},
    }


def _png(draw: Any, title: str, ylabel: str) -> str:
    """A 7×3.2 in figure drawn by `draw(axes)`, as a base64 PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7.0, 3.2), dpi=_DPI)
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    draw(axes)
    axes.set_title(title)
    axes.set_xlabel("time since start [s]")
    axes.set_ylabel(ylabel)
    axes.grid(alpha=0.3)
    if axes.get_legend_handles_labels()[0]:
        axes.legend(loc="upper right", fontsize="small")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return base64.b64encode(buffer.getvalue()).decode()


def _line(axes: Any, t_s: Sequence[float], values: Sequence[float | None], label: str) -> None:
    y = np.asarray([np.nan if v is None else v for v in values], dtype=float)
    axes.plot(t_s, y, marker=".", label=label)


def _plots(series: dict[str, Any]) -> list[tuple[str, str]]:
    t_s = series["t_s"]
    width = series["bin_s"] * 0.4

    def latency(axes: Any) -> None:
        _line(axes, t_s, series["rest_p50_ms"], "p50")
        _line(axes, t_s, series["rest_p99_ms"], "p99")

    def throughput(axes: Any) -> None:
        _line(axes, t_s, series["episodes_per_min"], "episodes / min")
        _line(axes, t_s, series["labels_per_min"], "labels / min")

    def errors(axes: Any) -> None:
        failed = series["failed_requests"]
        axes.bar(t_s, failed, width=width, align="edge", color="tab:red")
        axes.set_ylim(0, max(1, *failed) * 1.1)
        if not any(failed):
            axes.text(0.5, 0.5, "no failed request", ha="center", transform=axes.transAxes)

    def cpu(axes: Any) -> None:
        for name, points in sorted(series["cpu_cores"].items()):
            if points:
                axes.plot([p[0] for p in points], [p[1] for p in points], label=name)
        if not any(series["cpu_cores"].values()):
            axes.text(
                0.5, 0.5, "not measured (a running stack)", ha="center", transform=axes.transAxes
            )

    return [
        ("REST latency", _png(latency, "REST latency per bin", "latency [ms]")),
        ("Throughput", _png(throughput, "Throughput", "per minute")),
        ("Errors", _png(errors, "Failed requests per bin", "requests")),
        ("CPU per process", _png(cpu, "CPU per process", "cores")),
    ]


def _table(result: dict[str, Any]) -> str:
    keys = [k for k in HEADLINE if k in result]
    keys += [k for k in result if k not in HEADLINE and k != "config"]
    rows = "".join(
        f"<tr><th>{html.escape(k)}</th><td>{html.escape(json.dumps(result[k]))}</td></tr>"
        for k in keys
    )
    return f"<table>{rows}</table>"


def stack_line(result: dict[str, Any]) -> str:
    """What ran, in words: "PostgreSQL (…), 2 API replicas, 2 fleet shards"; the fields a
    run against a given URL lacks are left out."""
    parts = []
    database = result.get("database")
    if database is not None:
        name = {"postgresql": "PostgreSQL", "sqlite": "SQLite"}.get(database, database)
        version = result.get("database_version")
        parts.append(f"{name} ({version})" if version else name)
    replicas = result.get("api_replicas")
    if replicas is not None:
        parts.append(f"{replicas} API replica{'s' if replicas != 1 else ''}")
    shards = result.get("shards")
    if shards is not None:
        parts.append(f"{shards} fleet shard{'s' if shards != 1 else ''}")
    return ", ".join(parts)


def write_report(out_dir: Path, result: dict[str, Any], series: dict[str, Any]) -> Path:
    """Write ``loadtest.json`` (result and series) and ``loadtest.html`` into out_dir
    (made if missing); returns the HTML file's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "loadtest.json").write_text(
        json.dumps({"result": result, "series": series}, indent=2)
    )
    verdict = "ledger matches" if result.get("ledger_match") else "LEDGER MISMATCH"
    verdict_class = "ok" if result.get("ledger_match") else "bad"
    figures = "".join(
        f'<figure><img alt="{html.escape(title)}" src="data:image/png;base64,{png}">'
        f"<figcaption>{html.escape(title)}</figcaption></figure>"
        for title, png in _plots(series)
    )
    config = html.escape(json.dumps(result.get("config", {})))
    stack = html.escape(f"{result.get('stack', '')}: {stack_line(result)}".strip(": "))
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>dfactory load test</title>
<style>
body {{ font: 14px system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ text-align: left; padding: 2px 12px 2px 0; border-bottom: 1px solid #eee; }}
figure {{ display: inline-block; margin: 0 1em 1em 0; }}
.ok {{ color: #176f2c; }} .bad {{ color: #b00020; }}
</style></head><body>
<h1>dfactory load test: <span class="{verdict_class}">{verdict}</span></h1>
<p class="stack">{stack}</p>
<p><code>{config}</code></p>
{figures}
<h2>Result</h2>
{_table(result)}
</body></html>
"""
    path = out_dir / "loadtest.html"
    path.write_text(page)
    return path
