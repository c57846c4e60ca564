"""Offset pagination shared by every list endpoint."""

from __future__ import annotations

from typing import Annotated

from fastapi import Query
from pydantic import BaseModel

from kit.schemas import MAX_DB_INT


class PageParams(BaseModel):
    limit: int
    offset: int


def page_params(
    limit: Annotated[int, Query(ge=1, le=500, description="page size")] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_DB_INT, description="rows to skip")] = 0,
) -> PageParams:
    return PageParams(limit=limit, offset=offset)
