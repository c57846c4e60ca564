"""Typed settings, read from ``DFACTORY_*`` environment variables and an optional ``.env``.

Embedded defaults keep everything under ``var/`` so ``make run`` needs no configuration.
Production sets ``DFACTORY_ENVIRONMENT=production`` plus a real secret, database and Redis.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_SECRET_KEY = "dfactory-development-secret-change-me"
VAR_DIR = Path("var")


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
    embedded_redis_port: int = Field(default=6390, ge=1, le=65535)
    storage_dir: Path = Field(default=VAR_DIR / "storage")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    secret_key: str = DEFAULT_SECRET_KEY
    fleet_robots: int = Field(default=10, ge=0, le=1000, description="robots per fleet shard")
    fleet_shards: int = Field(default=1, ge=0, le=64)
    worker_concurrency: int = Field(default=1, ge=1, le=64)
    session_ttl_s: int = Field(default=7 * 24 * 3600, ge=60)
    login_attempts_per_minute: int = Field(default=10, ge=1)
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
    job_stale_after_s: float = Field(
        default=120.0, gt=0, description="a job whose heartbeat is older is re-queued"
    )
    job_reconcile_interval_s: float = Field(
        default=15.0, gt=0, description="how often each worker looks for stale jobs"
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

    @field_validator("redis_url")
    @classmethod
    def _known_redis(cls, value: str | None) -> str | None:
        if value in (None, ""):
            return None
        assert value is not None
        if not value.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError("expected redis://host:port/db, rediss://… or unix:///path")
        return value

    @model_validator(mode="after")
    def _no_default_secret_outside_development(self) -> Settings:
        if self.environment == "production" and self.secret_key == DEFAULT_SECRET_KEY:
            raise ValueError(
                "DFACTORY_SECRET_KEY is the development default; set a random secret "
                "(for example `python -c 'import secrets; print(secrets.token_urlsafe(32))'`)"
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

    def require_redis_url(self) -> str:
        """The Redis URL every process uses; the embedded one when none is configured."""
        return self.redis_url or f"redis://127.0.0.1:{self.embedded_redis_port}/0"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()


def setting_env_names() -> set[str]:
    """All ``DFACTORY_*`` variable names the settings object understands."""
    return {f"DFACTORY_{name.upper()}" for name in Settings.model_fields}
