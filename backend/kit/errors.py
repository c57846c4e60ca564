"""The one exception tree that crosses the API.

Every error a handler raises on purpose is a ``DFactoryError``: it carries the HTTP status,
a stable machine-readable ``code``, a human message and, where useful, what was expected.
``install_error_handlers`` renders them (and FastAPI's validation errors) as
``{"error": {"code", "message", "detail"}}``.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse


class DFactoryError(Exception):
    status_code = 400
    code = "bad_request"

    def __init__(self, message: str, *, detail: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.detail = detail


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


class InvalidInput(DFactoryError):
    status_code = 422
    code = "invalid_input"


class RateLimited(DFactoryError):
    status_code = 429
    code = "rate_limited"


class Unavailable(DFactoryError):
    status_code = 503
    code = "unavailable"


def error_body(code: str, message: str, detail: Any = None) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "detail": detail}}


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(DFactoryError)
    async def _dfactory_error(_request: Request, exc: DFactoryError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status_code == 401 else None
        return JSONResponse(
            error_body(exc.code, exc.message, exc.detail),
            status_code=exc.status_code,
            headers=headers,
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
