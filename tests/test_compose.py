"""docker-compose.yml cannot be run here (no engine), so check it against the real CLI."""

from __future__ import annotations

from pathlib import Path

import typer.main
import yaml

from backend.config import setting_env_names
from cli.main import app

ROOT = Path(__file__).resolve().parent.parent


def _compose() -> dict[str, object]:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _subcommands() -> set[str]:
    group = typer.main.get_group(app)
    return set(group.commands)


def test_every_dfactory_service_runs_a_real_subcommand() -> None:
    services = _compose()["services"]
    assert isinstance(services, dict)
    built = {name: svc for name, svc in services.items() if "build" in svc}
    assert {"api", "worker", "fleet-0", "fleet-1", "migrate"} <= set(built)
    known = _subcommands()
    for name, svc in built.items():
        command = svc["command"]
        assert command[0] in known, f"{name}: {command[0]!r} is not one of {sorted(known)}"
        check = svc.get("healthcheck", {}).get("test", [])
        if len(check) > 1 and check[1] == "dfactory":
            assert check[2] in known, f"{name} health check runs unknown {check[2]!r}"


def test_fleet_shards_hold_fifty_robots_each_with_distinct_ids() -> None:
    services = _compose()["services"]
    assert isinstance(services, dict)
    shards = []
    for name in ("fleet-0", "fleet-1"):
        command = services[name]["command"]
        assert command[command.index("--robots") + 1] == "50"
        shards.append(command[command.index("--shard") + 1])
    assert len(set(shards)) == 2


def test_every_variable_is_a_known_setting() -> None:
    compose = _compose()
    known = setting_env_names()
    env = compose["x-dfactory-env"]
    assert isinstance(env, dict)
    unknown = [k for k in env if k.startswith("DFACTORY_") and k not in known]
    assert unknown == [], f"compose sets unknown settings: {unknown}"
    services = compose["services"]
    assert isinstance(services, dict)
    for name, svc in services.items():
        if "build" in svc:
            assert svc["environment"] == env, f"{name} gets the shared environment"


def test_services_have_health_checks_and_volumes() -> None:
    compose = _compose()
    services = compose["services"]
    assert isinstance(services, dict)
    for name in ("postgres", "redis", "api", "worker", "fleet-0", "fleet-1"):
        assert "healthcheck" in services[name], name
    assert {"postgres-data", "episodes"} <= set(compose["volumes"])
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["dfactory"]' in dockerfile


def test_services_restart_when_they_die() -> None:
    services = _compose()["services"]
    assert isinstance(services, dict)
    policies = {name: svc.get("restart") for name, svc in services.items()}
    # One-shot migrations retry only a failure; everything else runs until stopped by hand.
    assert policies.pop("migrate") == "on-failure"
    assert policies and set(policies.values()) == {"unless-stopped"}, policies


def test_redis_requires_the_password_every_process_is_given() -> None:
    compose = _compose()
    env = compose["x-dfactory-env"]
    assert isinstance(env, dict)
    assert env["DFACTORY_REDIS_URL"].startswith("redis://:${REDIS_PASSWORD:?")
    redis_service = compose["services"]["redis"]  # type: ignore[index]
    command = " ".join(redis_service["command"])
    assert '--requirepass "$$REDIS_PASSWORD"' in command
    assert redis_service["environment"]["REDIS_PASSWORD"].startswith("${REDIS_PASSWORD:?")
    assert "REDISCLI_AUTH" in " ".join(redis_service["healthcheck"]["test"])
