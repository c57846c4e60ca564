"""Who is calling, and may they: every endpoint declares its roles through ``RoleGuard``.

Credentials are either ``Authorization: Bearer dft_…`` (REST clients; no CSRF since the
browser never sends it by itself) or the ``dfactory_session`` cookie (browsers), in
which case state-changing methods must echo the session's CSRF token in ``X-CSRF-Token``.
Admins pass every guard.
"""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session
from starlette.requests import HTTPConnection

from backend.auth import service
from backend.auth.models import ApiToken, Role, User, UserSession
from backend.auth.revocation import Credential
from backend.dependencies import SessionDep
from kit.errors import Forbidden, NotAuthenticated

SESSION_COOKIE = "dfactory_session"
CSRF_COOKIE = "dfactory_csrf"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


@dataclass(frozen=True)
class Principal:
    user: User
    session: UserSession | None  # None when authenticated by API token
    token: ApiToken | None = None  # None when authenticated by session cookie

    @property
    def credential(self) -> Credential:
        """What authenticated the request, for a socket to watch (``backend.auth.revocation``)."""
        if self.session is not None:
            return Credential(
                self.user.id, session_id=self.session.id, expires_at=self.session.expires_at
            )
        assert self.token is not None
        return Credential(self.user.id, token_id=self.token.id, expires_at=self.token.expires_at)


def _bearer(request: HTTPConnection) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value:
        return value.strip()
    if request.scope["type"] == "websocket":
        # Browsers cannot set headers on a WebSocket handshake; scripts may pass ?token=.
        return request.query_params.get("token") or None
    return None


def resolve_principal(db: Session, request: HTTPConnection, *, check_csrf: bool) -> Principal:
    """Authenticate a request (HTTP or WebSocket handshake).

    Raises:
        NotAuthenticated: no, invalid, revoked or expired credentials (401).
        Forbidden: cookie session without a matching CSRF token on an unsafe method (403).
    """
    bearer = _bearer(request)
    if bearer is not None:
        user, token = service.resolve_api_token(db, bearer)
        return Principal(user=user, session=None, token=token)
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        resolved = service.resolve_session(db, cookie)
        if resolved is None:
            raise NotAuthenticated("session expired or revoked; log in again")
        user, row = resolved
        if request.scope["type"] == "websocket":
            # Cookies ride along on cross-site WebSocket handshakes: the Origin must be ours.
            origin = request.headers.get("origin", "")
            host = request.headers.get("host", "")
            if origin and origin.split("://", 1)[-1] != host:
                raise Forbidden(f"WebSocket origin {origin!r} does not match host {host!r}")
        elif check_csrf and request.scope.get("method") not in SAFE_METHODS:
            sent = request.headers.get(CSRF_HEADER, "")
            if not hmac.compare_digest(sent, row.csrf_token):
                raise Forbidden(f"missing or wrong {CSRF_HEADER} header for a cookie session")
        return Principal(user=user, session=row)
    raise NotAuthenticated(
        "authentication required: send `Authorization: Bearer <api token>` or log in"
    )


def _either(names: list[str]) -> str:
    """``["a"]`` → "a", ``["a", "b", "c"]`` → "a, b or c": role names for a message."""
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


class RoleGuard:
    """Dependency that admits users holding any of ``roles`` (empty: any signed-in user)."""

    def __init__(self, *roles: Role) -> None:
        self.roles = frozenset(roles)

    def __call__(self, request: Request, db: SessionDep) -> Principal:
        principal = resolve_principal(db, request, check_csrf=True)
        user = principal.user
        if self.roles and Role.admin.value not in user.roles and not user.has_any_role(self.roles):
            needed = sorted(r.value for r in self.roles)
            raise Forbidden(
                f"this page needs the {_either(needed)} role "
                f"(your roles: {', '.join(user.roles) or 'none'})",
                detail={"needed_roles": needed, "your_roles": user.roles},
            )
        request.state.principal = principal
        return principal


AnyUser = Annotated[Principal, Depends(RoleGuard())]
AdminOnly = Annotated[Principal, Depends(RoleGuard(Role.admin))]
TutorOnly = Annotated[Principal, Depends(RoleGuard(Role.tutor))]
LabelerOnly = Annotated[Principal, Depends(RoleGuard(Role.labeler))]
SupervisorOnly = Annotated[Principal, Depends(RoleGuard(Role.supervisor))]
Staff = Annotated[Principal, Depends(RoleGuard(Role.supervisor, Role.labeler))]
