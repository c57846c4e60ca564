"""The error responses of every operation in the OpenAPI document, derived from its route.

FastAPI documents an operation's success response and, where it has parameters, a 422 in
FastAPI's own shape. ``document_errors`` adds what each route can answer besides, all with
the ``ErrorResponse`` body that ``install_error_handlers`` sends:

- 401 behind the guard dependency; 403 where the guard limits roles, or on a method that
  changes state (a cookie session must echo its CSRF token);
- 404 where the path names something (it may not exist);
- 400 and 413 where the operation takes a body (unreadable; over ``BodyLimitMiddleware``'s
  limit);
- 422 where it has parameters or a body, in the project's shape;
- 503 on a method that changes state (SQLite stayed locked by other processes' writers);
- and whatever a route declares itself in ``responses=`` (409, 429, 503…), given the body.

Clients and contract tests (schemathesis) then know every status code an operation sends.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from typing import Any, Protocol, cast

from fastapi import APIRouter, FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute

from kit.errors import ErrorResponse

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
REF_PREFIX = "#/components/schemas/"
ERROR_CONTENT = {"application/json": {"schema": {"$ref": f"{REF_PREFIX}ErrorResponse"}}}


class Guard(Protocol):
    """The authenticating dependency: it refuses anonymous callers and those without roles."""

    roles: frozenset[Any]


def document_errors(app: FastAPI, routers: Iterable[APIRouter], guard_type: type) -> None:
    """Make ``app.openapi()`` document the error responses of the routes in ``routers``.

    ``guard_type`` is the dependency class that authenticates (its instances have ``roles``,
    empty for "any signed-in user"); a route depending on one, directly or through another
    dependency, answers 401 and maybe 403.
    """
    routes = {
        (route.path_format, method.lower()): route
        for router in routers
        for route in router.routes
        if isinstance(route, APIRoute) and route.include_in_schema
        for method in route.methods or ()
    }
    generate: Callable[[], dict[str, Any]] = app.openapi

    def openapi() -> dict[str, Any]:
        # FastAPI caches the document; adding the same responses again changes nothing.
        schema = generate()
        for path, operations in schema.get("paths", {}).items():
            for method, operation in operations.items():
                route = routes.get((path, method))
                if route is not None:
                    _add_errors(operation, route, method.upper(), guard_type)
        _add_error_schemas(schema)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _add_errors(operation: dict[str, Any], route: APIRoute, method: str, guard_type: type) -> None:
    responses: dict[str, Any] = operation.setdefault("responses", {})
    guard = _find_guard(route.dependant, guard_type)
    derived: dict[int, str] = {}
    if guard is not None:
        derived[401] = "not signed in, or the API token or session is invalid or revoked"
        refusals = []
        if guard.roles:
            roles = sorted(str(getattr(role, "value", role)) for role in guard.roles)
            refusals.append(f"needs the {' or '.join(roles)} role")
        if method not in SAFE_METHODS:
            refusals.append("a cookie session must send its X-CSRF-Token")
        if refusals:
            derived[403] = "; ".join(refusals)
    if method not in SAFE_METHODS:
        derived[503] = (
            "the database stayed busy with other writes (SQLite); nothing changed, "
            "send it again after Retry-After seconds"
        )
    if "{" in route.path_format:
        derived[404] = "nothing with that id, or not visible to the caller"
    if route.body_field is not None:
        derived[400] = "the body could not be read (not UTF-8, or the upload broke off)"
        derived[413] = "request body over the size limit (DFACTORY_MAX_BODY_BYTES)"
        derived[422] = "invalid input: the failing fields and what was expected"
    for code, description in derived.items():
        responses.setdefault(str(code), {"description": description})
    if "422" in responses:
        responses["422"]["description"] = "invalid input: the failing fields and what was expected"
    for status, response in responses.items():
        if status[0] in "45":
            response["content"] = ERROR_CONTENT
    operation["responses"] = dict(sorted(responses.items()))


def _find_guard(dependant: Dependant, guard_type: type) -> Guard | None:
    for sub in dependant.dependencies:
        if isinstance(sub.call, guard_type):
            return cast(Guard, sub.call)
        found = _find_guard(sub, guard_type)
        if found is not None:
            return found
    return None


def _add_error_schemas(schema: dict[str, Any]) -> None:
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    model = ErrorResponse.model_json_schema(ref_template=REF_PREFIX + "{model}")
    components.update(model.pop("$defs", {}))
    components["ErrorResponse"] = model
    # Our 422s replaced FastAPI's; drop its shapes once nothing refers to them.
    for name in ("HTTPValidationError", "ValidationError"):
        if name in components:
            held = components.pop(name)
            if f'"{REF_PREFIX}{name}"' in json.dumps(schema):
                components[name] = held
