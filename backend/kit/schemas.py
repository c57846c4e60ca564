"""Base schema classes: write bodies reject unknown fields, read models come from ORM rows."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class WriteSchema(BaseModel):
    """Request bodies: unknown JSON fields are refused with a 422 naming the field."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)


class ReadSchema(BaseModel):
    model_config = ConfigDict(from_attributes=True)
