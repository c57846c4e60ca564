"""The ``dfactory`` command line: one entry point for every process and admin task."""

from __future__ import annotations

import copy
import getpass
import json
import logging
import os
import sys
from collections.abc import Callable
from typing import Annotated, Any

import typer

from backend.config import Settings
from backend.preflight import PreflightError, check_database, check_port, check_redis, load_settings
from bots.loadtest.cli import loadtest_command
from cli.bench import bench_app
from cli.experiment import experiment_app
from cli.export import export_app
from cli.pilot import pilot_command
from cli.render import render_command
from cli.train import train_command

app = typer.Typer(
    help="dfactory: backend of a robot data factory.", no_args_is_help=True, add_completion=False
)
user_app = typer.Typer(help="Manage user accounts.", no_args_is_help=True)
app.add_typer(user_app, name="user")
app.add_typer(bench_app, name="bench")
app.add_typer(experiment_app, name="experiment")
app.add_typer(export_app, name="export")
app.command("train")(train_command)
app.command("pilot")(pilot_command)
app.command("render")(render_command)
app.command("loadtest")(loadtest_command)


def _fail(exc: PreflightError) -> None:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2)


@app.command()
def up() -> None:
    """Start the whole stack on this machine (Redis, API, worker, fleet) and supervise it."""
    from backend.stack import run_stack

    try:
        settings = load_settings()
    except PreflightError as exc:
        _fail(exc)
    raise typer.Exit(run_stack(settings))


def forwarded_header_options(settings: Settings) -> dict[str, Any]:
    """uvicorn options: ``X-Forwarded-For``/``-Proto`` count only from DFACTORY_TRUSTED_PROXIES.

    uvicorn by itself believes them from 127.0.0.1 (or ``$FORWARDED_ALLOW_IPS``), so any
    local client could name its own address and dodge the per-address login limit.
    """
    return {
        "proxy_headers": bool(settings.trusted_proxies),
        "forwarded_allow_ips": list(settings.trusted_proxies),
    }


# What uvicorn logs, at ERROR with its own traceback, when a client sends a text frame that is
# not UTF-8; it has closed the socket with 1007 as the protocol says by then.
UVICORN_INVALID_UTF8 = "Invalid UTF-8 sequence received from client."


class ClientUtf8Warning(logging.Filter):
    """Turns uvicorn's record of a client's invalid UTF-8 into one WARNING line: the fault is
    the client's, handled already, and its traceback is of uvicorn's own protocol code."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno == logging.ERROR and record.msg == UVICORN_INVALID_UTF8:
            record.levelno, record.levelname = logging.WARNING, "WARNING"
            record.msg = "a client sent a text frame that is not UTF-8; closed it with 1007"
            record.exc_info, record.exc_text = None, None
        return True


def uvicorn_log_config() -> dict[str, Any]:
    """uvicorn's own logging config with `ClientUtf8Warning` on its ``uvicorn.error`` logger."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config["filters"] = {"client_utf8": {"()": ClientUtf8Warning}}
    config["loggers"]["uvicorn.error"]["filters"] = ["client_utf8"]
    return config


@app.command()
def api(
    host: Annotated[str | None, typer.Option(help="bind address (default DFACTORY_HOST)")] = None,
    port: Annotated[int | None, typer.Option(help="port (default DFACTORY_PORT)")] = None,
) -> None:
    """Run the API server (uvicorn)."""
    import uvicorn

    from backend.app import create_app
    from sim_fleet.collector import freeze_long_lived

    try:
        settings = load_settings()
        bind_host, bind_port = host or settings.host, port or settings.port
        check_port(bind_host, bind_port)
        check_redis(settings.require_redis_url())
        check_database(settings)
    except PreflightError as exc:
        _fail(exc)
    application = create_app(settings)
    freeze_long_lived()
    # The event consumer thread writes episodes with the ORM; handing the GIL back to the
    # event loop after 1 ms instead of 5 keeps those writes from stalling every socket.
    sys.setswitchinterval(0.001)
    uvicorn.run(
        application,
        host=bind_host,
        port=bind_port,
        log_level="warning",
        log_config=uvicorn_log_config(),
        # A tutor gets 30+ small states a second; deflating each costs the API more CPU than
        # the bytes it saves (docs/protocol.md).
        ws_per_message_deflate=False,
        **forwarded_header_options(settings),
    )


@app.command()
def worker(
    concurrency: Annotated[int | None, typer.Option(help="worker processes")] = None,
) -> None:
    """Run a Celery worker for jobs (velocity normalization, rewards, training, export)."""
    try:
        settings = load_settings()
        check_redis(settings.require_redis_url())
    except PreflightError as exc:
        _fail(exc)
    from workers.celery_app import app as celery_app

    # Jobs (training above all) take the CPU teleop leaves; children inherit the niceness.
    os.setpriority(
        os.PRIO_PROCESS, 0, max(settings.worker_priority, os.getpriority(os.PRIO_PROCESS, 0))
    )
    celery_app.worker_main(
        [
            "worker",
            "--loglevel=warning",
            f"--concurrency={concurrency or settings.worker_concurrency}",
            "--queues=dfactory",
            "--hostname=dfactory@%h",
            "--without-gossip",
            "--without-mingle",
        ]
    )


@app.command()
def fleet(
    robots: Annotated[int | None, typer.Option(help="robots in this shard")] = None,
    shard: Annotated[int, typer.Option(help="shard number, unique across the fleet")] = 0,
    speed: Annotated[float, typer.Option(help="sim seconds per wall second")] = 1.0,
    control_hz: Annotated[
        float | None, typer.Option(help="control rate in Hz (default: the settings' 100)")
    ] = None,
) -> None:
    """Run one fleet shard: K simulated robots stepped on a fixed clock."""
    from sim_fleet.shard import run_shard

    try:
        settings = load_settings()
        check_redis(settings.require_redis_url())
    except PreflightError as exc:
        _fail(exc)
    n_robots = settings.fleet_robots if robots is None else robots
    raise typer.Exit(
        run_shard(settings, n_robots=n_robots, shard=shard, speed=speed, control_hz=control_hz)
    )


@app.command("fleet-check")
def fleet_check(
    shard: Annotated[int, typer.Option(help="shard number")] = 0,
) -> None:
    """Exit 0 if the shard's robots have a fresh heartbeat (a container health check)."""
    import time

    from kit.redis import connect
    from sim_fleet import bus

    try:
        settings = load_settings()
        check_redis(settings.require_redis_url())
    except PreflightError as exc:
        _fail(exc)
    client = connect(settings.require_redis_url())
    entries = [e for e in bus.decode_registry(client.hgetall(bus.ROBOTS_KEY)) if e.shard == shard]
    online = [e for e in entries if e.online(time.time(), settings.heartbeat_timeout_s)]
    typer.echo(f"shard {shard}: {len(online)} of {len(entries)} robots online")
    raise typer.Exit(0 if online else 1)


@app.command()
def viewer(
    host: Annotated[
        str | None, typer.Option(help="bind address (default DFACTORY_VIEWER_HOST)")
    ] = None,
    port: Annotated[int | None, typer.Option(help="port (default DFACTORY_VIEWER_PORT)")] = None,
    url: Annotated[
        str | None, typer.Option(help="how the API reaches this viewer (default ws://HOST:PORT)")
    ] = None,
    shards: Annotated[
        str | None, typer.Option(help="comma-separated fleet shards to serve (default: all)")
    ] = None,
) -> None:
    """Run a 3D viewer process (viser) for fleet robots; the API relays browsers to it."""
    from backend.queue.signals import user_channel
    from viewer.server import ViewerConfig, run_viewer

    try:
        settings = load_settings()
        bind_host = host or settings.viewer_host
        bind_port = settings.viewer_port if port is None else port
        if bind_port:
            check_port(bind_host, bind_port, "DFACTORY_VIEWER_PORT")
        check_redis(settings.require_redis_url())
        served = tuple(int(s) for s in shards.split(",")) if shards else None
    except PreflightError as exc:
        _fail(exc)
    except ValueError:
        typer.echo(f"error: --shards {shards!r}; expected numbers such as 0,1", err=True)
        raise typer.Exit(2) from None
    config = ViewerConfig(
        redis_url=settings.require_redis_url(),
        secret_key=settings.secret_key,
        max_fps=settings.viewer_max_fps,
        events_channel=user_channel,
    )
    raise typer.Exit(run_viewer(config, host=bind_host, port=bind_port, url=url, shards=served))


@app.command()
def bot(
    count: Annotated[int, typer.Option(help="bot tutors to run", min=1)] = 1,
    task: Annotated[str, typer.Option(help="task the bots queue for")] = "pick_place",
    url: Annotated[
        str | None, typer.Option(help="the API (default http://DFACTORY_HOST:DFACTORY_PORT)")
    ] = None,
    episodes: Annotated[
        int | None, typer.Option(help="episodes per bot (default 1, or unlimited with --seconds)")
    ] = None,
    seconds: Annotated[float | None, typer.Option(help="stop after this many wall seconds")] = None,
    seed: Annotated[int, typer.Option(help="seed of the bots' operator styles")] = 0,
    auth: Annotated[str, typer.Option(help="log in with 'password' or per-run 'token's")] = (
        "password"
    ),
    processes: Annotated[int, typer.Option(help="worker processes sharing the bots", min=1)] = 1,
) -> None:
    """Run scripted bot tutors (bot-000, …) that teleoperate through the public protocol."""
    from bots.runner import run_bot_tutors
    from sim_fleet.tasks import UnknownTaskError, get_task

    try:
        settings = load_settings()
        check_database(settings)
        get_task(task)
    except PreflightError as exc:
        _fail(exc)
    except UnknownTaskError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if auth not in ("password", "token"):
        typer.echo(f"error: --auth {auth!r}; expected 'password' or 'token'", err=True)
        raise typer.Exit(2)
    if processes == 1:
        from sim_fleet.collector import freeze_long_lived

        freeze_long_lived()  # the bots run in this process
    summary = run_bot_tutors(
        settings.database_url,
        settings.secret_key,
        url or f"http://{settings.host}:{settings.port}",
        count=count,
        task=task,
        episodes=episodes if episodes is not None or seconds is not None else 1,
        duration_s=seconds,
        seed=seed,
        auth="token" if auth == "token" else "password",
        processes=processes,
    )
    typer.echo(json.dumps(summary))
    raise typer.Exit(0 if summary["errors"] == 0 else 1)


@app.command("bot-labeler")
def bot_labeler(
    count: Annotated[int, typer.Option(help="bot labelers to run", min=1)] = 1,
    seconds: Annotated[
        float | None, typer.Option(help="stop after this many wall seconds (default: when done)")
    ] = None,
    url: Annotated[
        str | None, typer.Option(help="the API (default http://DFACTORY_HOST:DFACTORY_PORT)")
    ] = None,
    kinds: Annotated[
        str, typer.Option(help="comma-separated label kinds: mcq,quality,thumbs,markers,comparison")
    ] = "mcq,quality,thumbs,markers,comparison",
    seed: Annotated[int, typer.Option(help="seed of the bots' noise models")] = 0,
    speedup: Annotated[
        float, typer.Option(help="watch this many times faster than a person (0: no waiting)")
    ] = 1.0,
) -> None:
    """Run bot labelers (bot-labeler-000, …) that label through the public API with tokens."""
    from bots.labeler import KINDS
    from bots.labeler_runner import run_bot_labelers

    try:
        settings = load_settings()
        check_database(settings)
    except PreflightError as exc:
        _fail(exc)
    chosen = [k.strip() for k in kinds.split(",") if k.strip()]
    if not chosen or set(chosen) - set(KINDS):
        typer.echo(f"error: --kinds {kinds!r}; expected some of {','.join(KINDS)}", err=True)
        raise typer.Exit(2)
    from sim_fleet.collector import freeze_long_lived

    freeze_long_lived()  # the bots run in this process
    summary = run_bot_labelers(
        settings.database_url,
        settings.secret_key,
        url or f"http://{settings.host}:{settings.port}",
        count=count,
        kinds=chosen,
        duration_s=seconds,
        seed=seed,
        speedup=speedup,
    )
    typer.echo(json.dumps(summary))
    raise typer.Exit(0 if summary["errors"] == 0 and summary["labels_lost"] == 0 else 1)


@app.command("bot-supervisor")
def bot_supervisor(
    supervisors: Annotated[int, typer.Option(help="bot supervisors to run", min=1)] = 1,
    duration: Annotated[
        float, typer.Option(help="wall seconds to answer alerts for", min=0.0)
    ] = 60.0,
    until: Annotated[
        str, typer.Option(help="correct until the next 'subtask' completes or the task is 'done'")
    ] = "subtask",
    correction_limit: Annotated[
        float, typer.Option(help="seconds before a correction ends the episode (failure)", min=1.0)
    ] = 40.0,
    url: Annotated[
        str | None, typer.Option(help="the API (default http://DFACTORY_HOST:DFACTORY_PORT)")
    ] = None,
    json_output: Annotated[
        bool, typer.Option("--json", help="print JSON (the only format)")
    ] = True,
) -> None:
    """Run bot supervisors (bot-supervisor-000, …) that answer needs-help alerts through the
    public API and correct the robots with the scripted expert."""
    from bots.supervisor import run_bot_supervisors

    try:
        settings = load_settings()
        check_database(settings)
    except PreflightError as exc:
        _fail(exc)
    if until not in ("subtask", "done"):
        typer.echo(f"error: --until {until!r}; expected 'subtask' or 'done'", err=True)
        raise typer.Exit(2)
    summary = run_bot_supervisors(
        settings.database_url,
        settings.secret_key,
        url or f"http://{settings.host}:{settings.port}",
        count=supervisors,
        duration_s=duration,
        until="done" if until == "done" else "subtask",
        correction_limit_s=correction_limit,
    )
    typer.echo(json.dumps(summary))
    raise typer.Exit(0 if summary["errors"] == 0 else 1)


@app.command()
def migrate(
    revision: Annotated[str, typer.Argument(help="target revision")] = "head",
) -> None:
    """Apply database migrations (the only way the schema changes)."""
    from backend import migrate as migrations

    try:
        settings = load_settings()
        check_database(settings)
    except PreflightError as exc:
        _fail(exc)
    migrations.upgrade(settings.database_url, revision)
    typer.echo(f"database at {revision}")


@user_app.command("create")
def user_create(
    username: str,
    role: Annotated[list[str], typer.Option("--role", help="tutor, labeler, supervisor, admin")],
    password: Annotated[str | None, typer.Option(help="prompted when omitted")] = None,
) -> None:
    """Create a user with one or more roles."""
    from backend.auth import service
    from backend.db import make_engine, make_session_factory, session_scope
    from kit.errors import DFactoryError

    try:
        settings = load_settings()
        check_database(settings)
    except PreflightError as exc:
        _fail(exc)
    secret = password or getpass.getpass("password: ")
    if len(secret) < 8:
        typer.echo("error: password must be at least 8 characters", err=True)
        raise typer.Exit(2)
    engine = make_engine(settings.database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            user = service.create_user(db, username=username, password=secret, roles=role)
            typer.echo(f"created user {user.username} (id {user.id}) with roles {user.roles}")
    except DFactoryError as exc:
        typer.echo(f"error: {exc.message} {exc.detail or ''}".rstrip(), err=True)
        raise typer.Exit(2) from None
    finally:
        engine.dispose()


@app.command()
def info() -> None:
    """Show the configuration in force and whether each dependency answers."""
    from backend import __version__

    try:
        settings = load_settings()
    except PreflightError as exc:
        _fail(exc)
    from kit.redis import redact_url

    shown = settings.model_dump(mode="json")
    shown["secret_key"] = "***"
    # URLs may carry passwords (the embedded Redis's always does).
    shown["redis_url"] = redact_url(settings.require_redis_url())
    shown["database_url"] = redact_url(settings.database_url)
    checks: dict[str, str] = {}
    probes: tuple[tuple[str, Callable[[], None]], ...] = (
        ("database", lambda: check_database(settings)),
        ("redis", lambda: check_redis(settings.require_redis_url())),
    )
    for name, probe in probes:
        try:
            probe()
            checks[name] = "ok"
        except PreflightError as exc:
            checks[name] = str(exc)
    typer.echo(json.dumps({"version": __version__, "settings": shown, "checks": checks}, indent=2))


def main() -> None:
    app(prog_name="dfactory")


if __name__ == "__main__":
    main()
