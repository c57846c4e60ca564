"""Generated secrets: one random value per installation, private, the same in every process."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import redis
from pydantic import ValidationError

from backend.config import DEFAULT_SECRET_KEY, Settings
from backend.preflight import PreflightError, check_redis
from kit.redis import redact_url

READ_SETTINGS = (
    "from backend.config import Settings; s = Settings(); "
    "print(s.secret_key, s.require_redis_url())"
)


@pytest.fixture()
def fresh_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory without var/ and an environment without secrets."""
    for name in ("DFACTORY_SECRET_KEY", "DFACTORY_REDIS_URL", "DFACTORY_ENVIRONMENT"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_an_unset_secret_is_generated_once_and_kept_private(fresh_dir: Path) -> None:
    first = Settings()
    assert first.secret_key != DEFAULT_SECRET_KEY and len(first.secret_key) >= 32
    assert Settings().secret_key == first.secret_key
    url = first.require_redis_url()
    password = (fresh_dir / "var" / "redis_password").read_text().strip()
    assert url == f"redis://:{password}@127.0.0.1:6390/0" and len(password) >= 32
    for name in ("secret_key", "redis_password"):
        assert stat.S_IMODE((fresh_dir / "var" / name).stat().st_mode) == 0o600
    assert Settings(secret_key="set-by-the-operator").secret_key == "set-by-the-operator"


def test_processes_started_together_agree_on_the_secrets(fresh_dir: Path) -> None:
    # The children of `dfactory up` each read their settings; whoever creates the files
    # first, all of them must sign and connect with the same values.
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", READ_SETTINGS], cwd=fresh_dir, env=env, stdout=subprocess.PIPE
        )
        for _ in range(8)
    ]
    outputs = {proc.communicate(timeout=60)[0] for proc in procs}
    assert all(proc.returncode == 0 for proc in procs)
    assert len(outputs) == 1
    assert sorted(p.name for p in (fresh_dir / "var").iterdir()) == [
        "redis_password",
        "secret_key",
    ]


def test_production_refuses_a_missing_known_or_short_secret(fresh_dir: Path) -> None:
    for secret in ({}, {"secret_key": DEFAULT_SECRET_KEY}, {"secret_key": "short"}):
        with pytest.raises(ValidationError, match="DFACTORY_SECRET_KEY"):
            Settings(environment="production", **secret)  # type: ignore[arg-type]
    assert not (fresh_dir / "var").exists(), "production never generates a secret"
    assert Settings(environment="production", secret_key="x" * 32).secret_key == "x" * 32


def test_an_unwritable_var_dir_names_the_setting(fresh_dir: Path) -> None:
    (fresh_dir / "var").write_text("a file where the folder should be")
    with pytest.raises(ValidationError, match="DFACTORY_SECRET_KEY is unset and var/secret_key"):
        Settings()


def test_urls_are_shown_without_their_password() -> None:
    assert redact_url("redis://:s3cret@127.0.0.1:6390/0") == "redis://:***@127.0.0.1:6390/0"
    assert redact_url("postgresql+psycopg://app:pw@db:5432/x") == (
        "postgresql+psycopg://app:***@db:5432/x"
    )
    assert redact_url("redis://127.0.0.1:6379/0") == "redis://127.0.0.1:6379/0"
    with pytest.raises(PreflightError) as refused:
        check_redis("redis://:s3cret@127.0.0.1:1/0")
    assert "s3cret" not in str(refused.value) and ":***@127.0.0.1:1" in str(refused.value)


def test_the_embedded_redis_refuses_clients_without_its_password(redis_url: str) -> None:
    # tests/services.py starts it as `dfactory up` does (start_redis_server with a password).
    with redis.Redis(port=urlsplit(redis_url).port) as anonymous:
        with pytest.raises(redis.AuthenticationError):
            anonymous.ping()
        assert redis.Redis.from_url(redis_url).config_get("protected-mode") == {
            "protected-mode": "yes"
        }
