"""Typed settings, read from ``DFACTORY_*`` environment variables and an optional ``.env``.

Embedded defaults keep everything under ``var/`` so ``make run`` needs no configuration.
Production sets ``DFACTORY_ENVIRONMENT=production`` plus a real secret, database and Redis.

Outside production an unset ``DFACTORY_SECRET_KEY`` means the random secret in
``var/secret_key``, and the embedded Redis's password is the one in ``var/redis_password``;
each is created (mode 0600) by the first process that needs it. Creation is atomic and never
replaces an existing file, so every process started in the same directory (all the children
of ``dfactory up``) reads the same value.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import secrets
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

# The secret every installation shared before secrets were generated: it is public, so
# production refuses it.
DEFAULT_SECRET_KEY = "dfactory-development-secret-change-me"
VAR_DIR = Path("var")
SECRET_KEY_FILE = VAR_DIR / "secret_key"
REDIS_PASSWORD_FILE = VAR_DIR / "redis_password"
MIN_PRODUCTION_SECRET_CHARS = 16


def read_or_create_secret(path: Path) -> str:
    """The secret stored in ``path``; a new random one (mode 0600) if the file is missing.

    The file is written under a temporary name and linked into place, which fails if another
    process got there first; then that process's secret is read. So concurrent first runs
    agree on one secret and a reader never sees a half-written file.

    Raises:
        OSError: the folder cannot be created or the file cannot be read or written.
    """
    with contextlib.suppress(FileNotFoundError):
        existing = path.read_text().strip()
        if existing:
            return existing
    path.parent.mkdir(parents=True, exist_ok=True)
    secret = secrets.token_urlsafe(32)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w") as out:
            out.write(secret + "\n")
            out.flush()
            os.fsync(out.fileno())
        # Fails when another process linked its file first; then theirs is read below.
        with contextlib.suppress(FileExistsError):
            os.link(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    return path.read_text().strip()


class Settings(BaseSettings):
    """Every setting dfactory reads. Field names map to ``DFACTORY_<NAME>``."""

    model_config = SettingsConfigDict(
        env_prefix="DFACTORY_", env_file=".env", extra="ignore", frozen=True
    )

    environment: Literal["development", "test", "production"] = "development"
    database_url: str = Field(
        default=f"sqlite:///{VAR_DIR / 'dfactory.db'}",
        description="SQLAlchemy URL: sqlite:///path or postgresql+psycopg://user:pw@host/db",
    )
    redis_url: str | None = Field(
        default=None,
        description="redis://host:port/db; unset means `dfactory up` starts an embedded Redis",
    )
    database_busy_timeout_s: float = Field(
        default=10.0,
        gt=0,
        le=600,
        description="SQLite only: how long a write waits for its turn among the process's "
        "writers, then for other processes' writers; after that the request gets a 503",
    )
    embedded_redis_port: int = Field(default=6390, ge=1, le=65535)
    storage_dir: Path = Field(default=VAR_DIR / "storage")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    secret_key: str = Field(
        default="",
        description="signs viewer tickets; unset: the random secret in var/secret_key "
        "(production must set it)",
    )
    fleet_robots: int = Field(default=10, ge=0, le=1000, description="robots per fleet shard")
    fleet_shards: int = Field(default=1, ge=0, le=64)
    fleet_size: int = Field(
        default=100,
        ge=0,
        le=10_000,
        description="robots dfactory up starts, in the shards the machine holds in real time "
        "(used when neither fleet_robots nor fleet_shards is set)",
    )
    pilot_runners: int = Field(
        default=1, ge=0, le=16, description="policy runners (dfactory pilot) dfactory up starts"
    )
    worker_concurrency: int = Field(default=1, ge=1, le=64)
    session_ttl_s: int = Field(default=7 * 24 * 3600, ge=60)
    login_attempts_per_minute: int = Field(
        default=10, ge=1, description="login attempts per username and minute, from any address"
    )
    login_attempts_per_ip_per_minute: int = Field(
        default=60, ge=1, description="login attempts per client address and minute, any username"
    )
    login_hash_slots: int = Field(
        default=2,
        ge=1,
        le=64,
        description="logins checking a password at once per API process (argon2 takes ~0.1 s "
        "and several cores); further logins wait up to login_hash_wait_s, then get a 503",
    )
    login_hash_wait_s: float = Field(default=1.0, gt=0, le=30)
    trusted_proxies: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="comma-separated addresses or networks (10.0.0.5,10.1.0.0/16) of reverse "
        "proxies whose X-Forwarded-For/-Proto headers are believed; empty: nobody's",
    )
    api_tokens_per_user: int = Field(
        default=20, ge=1, description="most unrevoked, unexpired API tokens one user may hold"
    )
    cookie_secure: bool = False
    heartbeat_timeout_s: float = Field(default=3.0, gt=0)
    fleet_control_hz: float = Field(
        default=100.0,
        gt=0,
        description="shard control rate in Hz (100 or 50: whole 10 ms physics steps); "
        "frames are recorded at 50 Hz either way",
    )
    fleet_render_budget_ms: float = Field(
        default=4.0, ge=0, description="camera rendering per recorded frame (50 Hz), wall ms"
    )
    worker_priority: int = Field(
        default=10, ge=0, le=19, description="CPU niceness of job workers (batch work yields)"
    )
    queue_grace_s: float = Field(
        default=30.0, ge=0, description="a disconnected tutor keeps their place this long"
    )
    teleop_commands_per_s: float = Field(default=120.0, gt=0)
    max_body_bytes: int = Field(
        default=1024 * 1024,
        ge=1024,
        description="largest HTTP request body in bytes; larger ones get 413 unread",
    )
    max_policy_upload_bytes: int = Field(
        default=2 * 1024**3,
        ge=1024,
        description="largest policy checkpoint upload (POST /api/policies) in bytes",
    )
    job_stale_after_s: float = Field(
        default=120.0, gt=0, description="a job whose heartbeat is older is re-queued"
    )
    job_reconcile_interval_s: float = Field(
        default=15.0, gt=0, description="how often each worker looks for stale jobs"
    )
    pairing: Literal["active", "random"] = Field(
        default="active",
        description="how /api/label/next picks comparison pairs: active (the most informative "
        "pair under the current ratings) or random (balanced random pairing)",
    )
    reward_debounce_s: float = Field(
        default=30.0,
        gt=0,
        le=3600,
        description="a task's reward job runs this long after the first label change, once "
        "for all the changes in between",
    )
    viewer_host: str = Field(default="127.0.0.1", description="bind address of `dfactory viewer`")
    viewer_port: int = Field(default=8100, ge=0, le=65535)
    viewer_max_fps: float = Field(
        default=50.0, ge=1, le=120, description="most 3D frames per robot and second"
    )

    @field_validator("database_url")
    @classmethod
    def _known_database(cls, value: str) -> str:
        if not value.startswith(("sqlite://", "postgresql://", "postgresql+psycopg://")):
            raise ValueError(
                "expected sqlite:///path or postgresql+psycopg://user:password@host:port/db"
            )
        if value.startswith("postgresql://"):
            value = "postgresql+psycopg://" + value.removeprefix("postgresql://")
        return value

    @field_validator("trusted_proxies", mode="before")
    @classmethod
    def _proxy_networks(cls, value: object) -> object:
        if isinstance(value, str):
            value = [part.strip() for part in value.split(",") if part.strip()]
        if isinstance(value, list):
            for entry in value:
                try:
                    ipaddress.ip_network(str(entry), strict=False)
                except ValueError:
                    raise ValueError(
                        f"{entry!r} is not an IP address or network; expected a comma-separated "
                        "list such as 10.0.0.5,10.1.0.0/16"
                    ) from None
        return value

    @field_validator("redis_url")
    @classmethod
    def _known_redis(cls, value: str | None) -> str | None:
        if value in (None, ""):
            return None
        assert value is not None
        if not value.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError("expected redis://host:port/db, rediss://… or unix:///path")
        return value

    @model_validator(mode="before")
    @classmethod
    def _generated_secret_key(cls, data: Any) -> Any:
        # Production gets no generated secret: the hosts of one deployment must share one.
        if not isinstance(data, dict) or "secret_key" in data:
            return data
        if data.get("environment") == "production":
            return data
        try:
            return {**data, "secret_key": read_or_create_secret(SECRET_KEY_FILE)}
        except OSError as exc:
            raise ValueError(
                f"DFACTORY_SECRET_KEY is unset and {SECRET_KEY_FILE} cannot be created "
                f"({exc}); set DFACTORY_SECRET_KEY or run where var/ is writable"
            ) from None

    @model_validator(mode="after")
    def _no_known_secret_in_production(self) -> Settings:
        hint = "(for example `python -c 'import secrets; print(secrets.token_urlsafe(32))'`)"
        if not self.secret_key:
            raise ValueError(f"DFACTORY_SECRET_KEY is not set; set a random secret {hint}")
        if self.environment != "production":
            return self
        if self.secret_key == DEFAULT_SECRET_KEY:
            raise ValueError(
                f"DFACTORY_SECRET_KEY is the old public development default; set a random "
                f"secret {hint}"
            )
        if len(self.secret_key) < MIN_PRODUCTION_SECRET_CHARS:
            raise ValueError(
                f"DFACTORY_SECRET_KEY has {len(self.secret_key)} characters; production needs "
                f"at least {MIN_PRODUCTION_SECRET_CHARS} random ones {hint}"
            )
        return self

    @property
    def episodes_dir(self) -> Path:
        return self.storage_dir / "episodes"

    @property
    def artifacts_dir(self) -> Path:
        return self.storage_dir / "artifacts"

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")

    def embedded_redis_password(self) -> str:
        """The embedded Redis's password, from ``var/redis_password`` (created if missing)."""
        return read_or_create_secret(REDIS_PASSWORD_FILE)

    def require_redis_url(self) -> str:
        """The Redis URL every process uses; the embedded one, with its password, when none
        is configured. The URL carries a secret: show it only through `redact_url`."""
        if self.redis_url:
            return self.redis_url
        password = self.embedded_redis_password()
        return f"redis://:{password}@127.0.0.1:{self.embedded_redis_port}/0"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()


def setting_env_names() -> set[str]:
    """All ``DFACTORY_*`` variable names the settings object understands."""
    return {f"DFACTORY_{name.upper()}" for name in Settings.model_fields}
