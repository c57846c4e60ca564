"""Health report bodies."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field


class ComponentHealth(BaseModel):
    status: Literal["ok", "failing"]
    detail: Any = None


class HealthReport(BaseModel):
    status: Literal["ok", "degraded"]
    components: dict[str, ComponentHealth]
    checked_at: float = Field(description="UNIX time in [s] of the probes this report shows")
