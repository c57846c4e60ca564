"""Every API endpoint declares its roles; walk the whole role × endpoint matrix over HTTP."""

from __future__ import annotations

import re

import httpx
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from sqlalchemy.orm import Session

from backend.app import API_ROUTERS
from backend.auth.dependencies import RoleGuard
from backend.auth.models import Role
from tests.factories import bearer, make_user, token_for

# Endpoints anyone may call: health for load balancers, login to get credentials.
PUBLIC = {("GET", "/api/health"), ("POST", "/api/auth/login")}


def _guard(dependant: Dependant) -> RoleGuard | None:
    for sub in dependant.dependencies:
        if isinstance(sub.call, RoleGuard):
            return sub.call
        found = _guard(sub)
        if found is not None:
            return found
    return None


def _api_routes() -> list[tuple[str, str, RoleGuard | None]]:
    rows = []
    for router in API_ROUTERS:
        for route in router.routes:
            assert isinstance(route, APIRoute)
            for method in sorted(route.methods - {"HEAD"}):
                rows.append((method, route.path, _guard(route.dependant)))
    assert len(rows) > 10, "the route walk found the API"
    return rows


def _concrete(path: str) -> str:
    # An id that matches no row, so a permitted DELETE cannot revoke the caller's own token.
    return re.sub(r"\{[^}]+\}", "999999", path)


def test_every_endpoint_is_public_or_guarded() -> None:
    unguarded = [(m, p) for m, p, g in _api_routes() if g is None and (m, p) not in PUBLIC]
    assert unguarded == [], f"endpoints without a RoleGuard: {unguarded}"


def test_role_matrix(http: httpx.Client, db: Session) -> None:
    tokens = {role: token_for(db, make_user(db, role.value)) for role in Role}
    checked = 0
    for method, path, guard in _api_routes():
        if guard is None:
            continue
        url = _concrete(path)
        anonymous = http.request(method, url)
        assert anonymous.status_code == 401, f"{method} {path} without credentials"
        for role, token in tokens.items():
            allowed = not guard.roles or role in guard.roles or role is Role.admin
            res = http.request(method, url, headers=bearer(token))
            if allowed:
                assert res.status_code not in (401, 403), f"{method} {path} as {role}: {res.text}"
            else:
                assert res.status_code == 403, f"{method} {path} as {role}"
                assert res.json()["error"]["code"] == "forbidden"
            checked += 1
    assert checked >= 40
