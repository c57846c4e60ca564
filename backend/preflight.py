"""Start-up checks that turn a misconfiguration into one line saying what and how to fix it."""

from __future__ import annotations

from pydantic import ValidationError
from sqlalchemy import text

from backend.config import Settings
from backend.db import make_engine
from kit.redis import connect, port_is_free, redact_url


class PreflightError(Exception):
    """A start-up problem; ``str()`` is the single line shown to the operator."""


def load_settings() -> Settings:
    try:
        return Settings()
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "settings"
        name = f"DFACTORY_{field.upper()}" if first["loc"] else "DFACTORY_* settings"
        raise PreflightError(f"configuration error: {name}: {first['msg']}") from None


def check_database(settings: Settings) -> None:
    engine = make_engine(settings.database_url)
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        reason = str(exc).splitlines()[0]
        raise PreflightError(
            f"cannot reach the database ({reason}); check DFACTORY_DATABASE_URL"
        ) from None
    finally:
        engine.dispose()


def check_redis(url: str) -> None:
    client = connect(url, timeout_s=2.0)
    try:
        client.ping()
    except Exception as exc:
        raise PreflightError(
            f"cannot reach Redis at {redact_url(url)} ({exc}); check DFACTORY_REDIS_URL or "
            "unset it to let `dfactory up` start an embedded Redis"
        ) from None
    finally:
        client.close()


def check_port(host: str, port: int, variable: str = "DFACTORY_PORT") -> None:
    if not port_is_free(host, port):
        raise PreflightError(
            f"port {port} on {host} is already in use; stop the other server or set {variable}"
        )
