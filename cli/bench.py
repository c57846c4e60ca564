"""``dfactory bench …``: benchmarks that print one JSON object (see docs/benchmarks.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

bench_app = typer.Typer(help="Benchmarks; each prints one JSON object.", no_args_is_help=True)


@bench_app.command("fleet")
def bench_fleet(
    robots: Annotated[int, typer.Option(help="robots in the shard")] = 100,
    seconds: Annotated[float, typer.Option(help="measured wall seconds")] = 30.0,
    task: Annotated[str, typer.Option(help="task every robot runs")] = "pick_place",
    control_hz: Annotated[float, typer.Option(help="the shard's control rate in Hz")] = 100.0,
    idle: Annotated[
        int, typer.Option(min=0, help="extra robots with no session, waiting for a tutor")
    ] = 0,
    shards: Annotated[
        int, typer.Option(min=1, max=64, help="shards run at once, each with these robots")
    ] = 1,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """One shard (or several at once), every robot recording an episode under a scripted
    command stream."""
    from sim_fleet.bench import run_fleet_benchmark

    result = run_fleet_benchmark(
        robots, seconds, task, control_hz=control_hz, idle=idle, shards=shards
    )
    typer.echo(json.dumps(result))


@bench_app.command("pilot")
def bench_pilot(
    robots: Annotated[int, typer.Option(help="deployed robots, all driven by one runner")] = 10,
    seconds: Annotated[float, typer.Option(help="measured wall seconds")] = 20.0,
    policy: Annotated[
        Path | None,
        typer.Option(help="policy folder to run (default: the scripted expert)", exists=True),
    ] = None,
    task: Annotated[str, typer.Option(help="task every robot runs")] = "pick_place",
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """A private Redis and shard, N robots deployed, one policy runner driving them."""
    from sim_fleet.pilot.bench import run_pilot_benchmark

    typer.echo(json.dumps(run_pilot_benchmark(robots, seconds, policy, task)))


@bench_app.command("takeover")
def bench_takeover(
    robots: Annotated[int, typer.Option(help="deployed robots, driven by one runner", min=1)] = 4,
    takeovers: Annotated[int, typer.Option(help="takeovers, round robin", min=1)] = 20,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Takeover request to the first supervisor command applied, on a private stack."""
    from bots.takeover_bench import run_takeover_benchmark

    typer.echo(json.dumps(run_takeover_benchmark(robots, takeovers)))


@bench_app.command("supervise")
def bench_supervise(
    robots: Annotated[int, typer.Option(help="deployed robots, driven by one runner", min=1)] = 50,
    seconds: Annotated[float, typer.Option(help="measured wall seconds", min=1.0)] = 60.0,
    supervisors: Annotated[int, typer.Option(help="bot supervisors", min=1)] = 5,
    stalling: Annotated[
        float, typer.Option(help="share of the robots on the random baseline", min=0.0, max=1.0)
    ] = 0.2,
    until: Annotated[
        str, typer.Option(help="correct until the next 'subtask' or the task is 'done'")
    ] = "done",
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Policies on a private fleet, some stalling, their alerts answered by bot supervisors."""
    from bots.supervise_bench import run_supervise_benchmark

    if until not in ("subtask", "done"):
        typer.echo(f"error: --until {until!r}; expected 'subtask' or 'done'", err=True)
        raise typer.Exit(2)
    result = run_supervise_benchmark(
        robots,
        seconds,
        supervisors=supervisors,
        stalling=stalling,
        until="done" if until == "done" else "subtask",
    )
    typer.echo(json.dumps(result))


@bench_app.command("vn")
def bench_vn(
    episodes: Annotated[int, typer.Option(help="synthetic 50 Hz demonstrations")] = 100,
    seed: Annotated[int, typer.Option(help="seed of the synthetic operators")] = 0,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Velocity normalization: pure frame selection, and the whole dataset job on MCAP files."""
    from workers.datasets.bench import benchmark_vn_job
    from workers.vn_bench import benchmark_pure_vn

    pure = benchmark_pure_vn(episodes, seed=seed)
    job = benchmark_vn_job(episodes, seed=seed)
    typer.echo(
        json.dumps(
            {
                "episodes": episodes,
                "pure_x_realtime": pure["pure_x_realtime"],
                "job_x_realtime": job["job_x_realtime"],
                "pure": pure,
                "job": job,
            }
        )
    )


@bench_app.command("teleop")
def bench_teleop(
    sessions: Annotated[int, typer.Option(help="bot tutors, one robot each")] = 100,
    seconds: Annotated[float, typer.Option(help="wall seconds the bots drive")] = 60.0,
    task: Annotated[str, typer.Option(help="task every bot queues for")] = "pick_place",
    url: Annotated[
        str | None, typer.Option(help="use this running stack instead of a private one")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of the bots' styles")] = 0,
    bot_processes: Annotated[
        int | None,
        typer.Option(help="processes running the bots (default: one per core, at most 4)", min=1),
    ] = None,
    shards: Annotated[int, typer.Option(help="fleet shards of the private stack", min=1)] = 1,
    robots: Annotated[
        int | None,
        typer.Option(
            help="robots of the private fleet, at least one per session (default: as many"
            " as sessions); the others wait for a tutor, as in a fleet larger than its shift",
            min=1,
        ),
    ] = None,
    control_hz: Annotated[
        float | None,
        typer.Option(help="control rate of the private fleet in Hz (default: the settings')"),
    ] = None,
    bot_nice: Annotated[
        int,
        typer.Option(help="CPU niceness of the bot processes (0 to 19)", min=0, max=19),
    ] = 0,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Bot tutors teleoperating through the public protocol: latency, throughput, losses."""
    from bots.bench import run_teleop_benchmark

    if robots is not None and robots < sessions:
        typer.echo(
            f"error: --robots {robots} for {sessions} sessions; expected at least one robot"
            " per session",
            err=True,
        )
        raise typer.Exit(2)
    result = run_teleop_benchmark(
        sessions,
        seconds,
        task=task,
        url=url,
        seed=seed,
        bot_processes=bot_processes,
        bot_nice=bot_nice,
        shards=shards,
        control_hz=control_hz,
        robots=robots,
    )
    typer.echo(json.dumps(result))


@bench_app.command("label")
def bench_label(
    labelers: Annotated[int, typer.Option(help="bot labelers labeling at once", min=1)] = 50,
    seconds: Annotated[float, typer.Option(help="wall seconds the bots label", min=1)] = 60.0,
    episodes: Annotated[
        int, typer.Option(help="demonstrations recorded for them (private stack)", min=2)
    ] = 40,
    tasks: Annotated[
        str, typer.Option(help="comma-separated tasks of those demonstrations")
    ] = "pick_place,handover,pack_items",
    speedup: Annotated[
        float, typer.Option(help="bots watch this many times faster than a person (0: no wait)")
    ] = 10.0,
    seed: Annotated[int, typer.Option(help="seed of the demonstrations and the bots")] = 0,
    url: Annotated[
        str | None, typer.Option(help="use this running stack instead of a private one")
    ] = None,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Bot labelers labeling through the public API: throughput, latency, CPU, losses."""
    from bots.label_bench import run_label_benchmark
    from sim_fleet.tasks import UnknownTaskError, get_task

    chosen = [t.strip() for t in tasks.split(",") if t.strip()]
    try:
        for task in chosen:
            get_task(task)
    except UnknownTaskError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if not chosen:
        typer.echo("error: --tasks is empty; expected e.g. pick_place,handover", err=True)
        raise typer.Exit(2)
    result = run_label_benchmark(
        labelers, seconds, episodes=episodes, tasks=chosen, speedup=speedup, seed=seed, url=url
    )
    typer.echo(json.dumps(result))


@bench_app.command("ranking")
def bench_ranking(
    episodes: Annotated[int, typer.Option(help="episodes to rank", min=2)] = 200,
    seeds: Annotated[int, typer.Option(help="independent runs averaged", min=1)] = 3,
    labelers: Annotated[int, typer.Option(help="bot labelers taking turns", min=1)] = 20,
    qualities: Annotated[
        str, typer.Option(help="ground-truth qualities: uniform or recorded")
    ] = "uniform",
    max_comparisons: Annotated[
        int | None, typer.Option(help="most comparisons per run (default 100 per episode)", min=1)
    ] = None,
    seed: Annotated[int, typer.Option(help="the first seed")] = 0,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Random vs active pairing: comparisons until the ranking reaches Kendall τ 0.9."""
    from bots.ranking_bench import QUALITY_DISTRIBUTIONS, run_ranking_benchmark

    if qualities not in QUALITY_DISTRIBUTIONS:
        choices = ", ".join(QUALITY_DISTRIBUTIONS)
        typer.echo(f"error: --qualities {qualities!r}; expected one of {choices}", err=True)
        raise typer.Exit(2)
    result = run_ranking_benchmark(
        episodes,
        seeds=seeds,
        labelers=labelers,
        qualities=qualities,
        max_comparisons=max_comparisons,
        first_seed=seed,
    )
    typer.echo(json.dumps(result))


@bench_app.command("queue")
def bench_queue(
    robots: Annotated[int, typer.Option(help="robots; twice as many tutors queue", min=1)] = 20,
    handoffs: Annotated[int, typer.Option(help="robot handoffs to measure", min=1)] = 200,
    hold_min_s: Annotated[float, typer.Option(help="shortest hold of a robot [s]", min=0)] = 1.0,
    hold_max_s: Annotated[float, typer.Option(help="longest hold of a robot [s]", min=0)] = 3.0,
    shift_start: Annotated[
        bool, typer.Option("--shift-start", help="one tutor per robot, all joining at once")
    ] = False,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Robot released → the next tutor's `assigned` message, over real sockets."""
    from bots.queue_bench import run_queue_benchmark, run_shift_start_benchmark

    if shift_start:
        typer.echo(json.dumps(run_shift_start_benchmark(robots)))
        return
    if hold_max_s < hold_min_s:
        typer.echo(f"error: --hold-max-s {hold_max_s} is below --hold-min-s {hold_min_s}", err=True)
        raise typer.Exit(2)
    result = run_queue_benchmark(robots, handoffs, hold_s=(hold_min_s, hold_max_s))
    typer.echo(json.dumps(result))


@bench_app.command("viewer")
def bench_viewer(
    clients: Annotated[int, typer.Option(help="concurrent 3D views", min=1)] = 20,
    viewers: Annotated[int, typer.Option(help="viewer processes (clients round robin)", min=1)] = 1,
    robots: Annotated[int, typer.Option(help="robots streaming state at 50 Hz", min=1)] = 4,
    seconds: Annotated[float, typer.Option(help="measured wall seconds")] = 10.0,
    client_processes: Annotated[int, typer.Option(help="processes running the clients")] = 2,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Concurrent 3D views per viewer process at >= 30 Hz, and scaling over processes."""
    from viewer.bench import run_viewer_benchmark

    result = run_viewer_benchmark(
        clients, viewers=viewers, robots=robots, seconds=seconds, client_processes=client_processes
    )
    typer.echo(json.dumps(result))


@bench_app.command("replay")
def bench_replay(
    viewers: Annotated[int, typer.Option(help="labelers opening the replay at once", min=1)] = 50,
    opens: Annotated[int, typer.Option(help="replays each labeler opens in a row", min=1)] = 4,
    seconds: Annotated[
        float, typer.Option(help="length of the recorded episode [s]", min=1)
    ] = 60.0,
    browser: Annotated[
        bool, typer.Option("--browser", help="also time the replay page in Chromium")
    ] = False,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Opening a recorded episode's replay: build cold and warm, one labeler, many at once."""
    from backend.replay.bench import run_replay_benchmark

    result = run_replay_benchmark(viewers, opens=opens, duration_s=seconds, browser=browser)
    typer.echo(json.dumps(result))


@bench_app.command("policy")
def bench_policy(
    robots: Annotated[int, typer.Option(min=1, help="robots per inference batch")] = 100,
    steps: Annotated[int, typer.Option(min=1, help="training steps per head")] = 200,
    demos: Annotated[int, typer.Option(min=1, help="bot demonstrations to train on")] = 10,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON (the only format)")] = True,
) -> None:
    """Training samples/s and inference ms per batch of both policy heads, on this CPU."""
    from bots.policy_bench import run_policy_bench

    print(json.dumps(run_policy_bench(robots=robots, steps=steps, demos=demos)))
