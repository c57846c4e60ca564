"""The one exception tree that crosses the API.

Every error a handler raises on purpose is a ``DFactoryError``: it carries the HTTP status,
a stable machine-readable ``code``, a human message and, where useful, what was expected.
``install_error_handlers`` renders them (and FastAPI's validation errors, the router's
404/405, and SQLite's "database is locked" as a 503) as ``{"error": {"code", "message",
"detail"}}``, the ``ErrorResponse`` model.
"""

from __future__ import annotations

import math
from collections.abc import MutableMapping
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field
from sqlalchemy.exc import DataError, OperationalError
from starlette.exceptions import HTTPException
from starlette.routing import Match


class DFactoryError(Exception):
    status_code = 400
    code = "bad_request"

    def __init__(
        self, message: str, *, detail: Any = None, retry_after_s: float | None = None
    ) -> None:
        super().__init__(message)
        self.message = message
        self.detail = detail
        # Sent as `Retry-After` (whole seconds, at least 1); every 429 carries one.
        self.retry_after_s = retry_after_s


class NotAuthenticated(DFactoryError):
    status_code = 401
    code = "not_authenticated"


class Forbidden(DFactoryError):
    status_code = 403
    code = "forbidden"


class NotFound(DFactoryError):
    status_code = 404
    code = "not_found"


class Conflict(DFactoryError):
    status_code = 409
    code = "conflict"


class ContentTooLarge(DFactoryError):
    status_code = 413
    code = "too_large"


class InvalidInput(DFactoryError):
    status_code = 422
    code = "invalid_input"


class RateLimited(DFactoryError):
    status_code = 429
    code = "rate_limited"


class Unavailable(DFactoryError):
    status_code = 503
    code = "unavailable"


# What SQLite says when a write waited out its busy timeout (the request was rolled back).
DATABASE_LOCKED = ("database is locked", "database table is locked")
DATABASE_BUSY_RETRY_S = 1


def database_locked(exc: OperationalError) -> bool:
    return any(text in str(exc.orig) for text in DATABASE_LOCKED)


class ErrorInfo(BaseModel):
    code: str = Field(description="stable machine-readable code, e.g. not_found")
    message: str = Field(description="what went wrong, for a person")
    detail: Any = Field(description="what was expected, or the failing fields; may be null")


class ErrorResponse(BaseModel):
    """The body of every error response."""

    error: ErrorInfo


def error_body(code: str, message: str, detail: Any = None) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "detail": detail}}


HTTP_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(app: Any, scope: MutableMapping[str, Any]) -> list[str]:
    """Every method some route serves at the request's path (for a 405's ``Allow``).

    The router answers 405 from the first route whose path matches, which knows only its
    own methods; FastAPI declares one route per method, so that list would be incomplete.
    """
    return [
        method
        for method in HTTP_METHODS
        if any(route.matches({**scope, "method": method})[0] is Match.FULL for route in app.routes)
    ]


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(DFactoryError)
    async def _dfactory_error(_request: Request, exc: DFactoryError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status_code == 401 else {}
        if exc.retry_after_s is not None or exc.status_code == 429:
            headers["Retry-After"] = str(max(1, math.ceil(exc.retry_after_s or 1)))
        return JSONResponse(
            error_body(exc.code, exc.message, exc.detail),
            status_code=exc.status_code,
            headers=headers,
        )

    @app.exception_handler(HTTPException)
    async def _http_error(request: Request, exc: HTTPException) -> Response:
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            methods = allowed_methods(request.app, request.scope)
            if methods:
                headers["Allow"] = ", ".join(methods)
        if exc.status_code in (204, 304):  # no body allowed
            return Response(status_code=exc.status_code, headers=headers)
        try:
            phrase = HTTPStatus(exc.status_code).phrase
        except ValueError:  # a code outside the standard ones
            phrase = "HTTP error"
        message = exc.detail if isinstance(exc.detail, str) else phrase
        return JSONResponse(
            error_body(phrase.lower().replace(" ", "_"), message),
            status_code=exc.status_code,
            headers=headers,
        )

    @app.exception_handler(DataError)
    async def _unstorable_value(_request: Request, exc: DataError) -> JSONResponse:
        # PostgreSQL refuses what SQLite stores (NUL characters in text, over-long strings);
        # the request's transaction was rolled back, so nothing changed.
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig else "invalid value"
        return JSONResponse(
            error_body(
                "invalid_input",
                f"the database refused a value: {reason}",
                {"expected": "text without NUL characters, within the documented lengths"},
            ),
            status_code=422,
        )

    @app.exception_handler(OperationalError)
    async def _database_busy(_request: Request, exc: OperationalError) -> JSONResponse:
        # Writers of other processes (workers, the command line) kept SQLite's lock past
        # the busy timeout; the transaction was rolled back, so sending again is safe.
        if not database_locked(exc):
            raise exc
        return JSONResponse(
            error_body(
                "database_busy",
                "the database is busy with other writes; nothing was changed, send it again",
                {"retry_after_s": DATABASE_BUSY_RETRY_S},
            ),
            status_code=503,
            headers={"Retry-After": str(DATABASE_BUSY_RETRY_S)},
        )

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        fields = [
            {
                "field": ".".join(str(part) for part in err["loc"]),
                "message": err["msg"],
                "type": err["type"],
            }
            for err in exc.errors()
        ]
        return JSONResponse(
            error_body("invalid_input", "request validation failed", fields), status_code=422
        )
