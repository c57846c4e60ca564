"""``dfactory bench policy`` trains each head on real bot demonstrations and times batched
inference on live frames; its JSON holds the numbers docs/benchmarks.md quotes."""

from __future__ import annotations

import subprocess
import sys

from bots.policy_bench import run_policy_bench


def test_the_policy_bench_reports_throughput_and_latency_per_head() -> None:
    out = run_policy_bench(demos=2, steps=4, robots=3, repeats=2)
    assert set(out["heads"]) == {"chunk", "flow"}
    for head in out["heads"].values():
        assert head["train_steps"] == 4
        assert head["train_samples_per_s"] > 0
        assert 0 < head["inference_ms_p50"] <= head["inference_ms_p99"]
    assert out["robots_per_batch"] == 3 and out["dataset_frames"] > 0
    assert all(probe > 0 for probe in out["machine_probe_us"])


def test_bad_options_are_refused_before_any_work() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "cli", "bench", "policy", "--robots", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert "--robots" in run.stderr
    assert run.stdout == ""  # nothing half-printed
