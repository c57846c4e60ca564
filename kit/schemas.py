"""Base schema classes and the shared field types of requests.

Write bodies reject unknown fields, non-finite numbers and non-boolean flags; read models
come from ORM rows. ``DbId`` bounds every integer id a client sends to what the databases
store, and ``IsoDatetime`` takes ISO 8601 only, so bad input is a 422, never a 500.
"""

from __future__ import annotations

import datetime as dt
import re
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

# SQLite and PostgreSQL store integers in 64 signed bits; larger ones raise in the driver.
MAX_DB_INT = 2**63 - 1

DbId = Annotated[int, Field(ge=1, le=MAX_DB_INT, description="a row id: 1 to 2^63-1")]

_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def _iso_only(value: Any) -> Any:
    # Pydantic reads numbers (and numeric strings) as Unix timestamps; a filter that takes
    # `0.5` for 1970-01-01T00:00:00.5Z hides the client's mistake, so refuse them.
    if isinstance(value, bool | int | float) or (
        isinstance(value, str) and _NUMBER.fullmatch(value.strip())
    ):
        raise ValueError(
            f"expected an ISO 8601 date-time such as 2024-05-01T12:00:00Z, got {value!r}"
        )
    return value


IsoDatetime = Annotated[dt.datetime, BeforeValidator(_iso_only)]


class WriteSchema(BaseModel):
    """Request bodies: unknown JSON fields are refused with a 422 naming the field.

    NaN and infinities are refused too (Python's JSON parser accepts them, and they do not
    survive the trip back out as JSON). Flags are declared ``StrictBool``: only
    ``true``/``false``, never ``0``/``1`` or ``"yes"``.
    """

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True, allow_inf_nan=False)


class ReadSchema(BaseModel):
    model_config = ConfigDict(from_attributes=True)
