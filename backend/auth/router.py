"""Auth endpoints: login/logout, the current user, API tokens and user administration.

Logins are limited per client address and per username (``ratelimit``), and at most
``login_hash_slots`` password checks run at once per process: argon2 takes ~0.1 s of
several cores, and unbounded it would starve every other request of CPU and threads.
"""

from __future__ import annotations

from typing import Annotated

import redis
from fastapi import APIRouter, Depends, Request, Response
from starlette.concurrency import run_in_threadpool

from backend.auth import revocation, service
from backend.auth.dependencies import CSRF_COOKIE, SESSION_COOKIE, AdminOnly, AnyUser
from backend.auth.models import Role
from backend.auth.schemas import (
    ApiTokenCreate,
    ApiTokenCreated,
    ApiTokenPublic,
    LoginRequest,
    LoginResponse,
    PasswordChange,
    PasswordChanged,
    UserCreate,
    UserPublic,
    UsersPublic,
    UserUpdate,
)
from backend.config import Settings
from backend.dependencies import RedisDep, SessionDep, SettingsDep
from kit import ratelimit
from kit.errors import Forbidden, NotAuthenticated
from kit.pagination import PageParams, page_params
from kit.schemas import DbId

router = APIRouter(prefix="/api", tags=["auth"])
Page = Annotated[PageParams, Depends(page_params)]


def _count_password_attempt(
    client: redis.Redis, settings: Settings, username: str, client_ip: str | None
) -> None:
    """One login (or password change) attempt against the per-address and per-user limits.

    ``client_ip`` is the peer, or the client a trusted proxy names (uvicorn resolves
    ``X-Forwarded-For`` only from ``DFACTORY_TRUSTED_PROXIES``).

    Raises:
        RateLimited: either limit is used up (429 with ``Retry-After``).
    """
    if client_ip is not None:
        ratelimit.hit(
            client,
            f"ratelimit:login:ip:{client_ip}",
            limit=settings.login_attempts_per_ip_per_minute,
            window_s=60,
            what="login attempts from your address",
        )
    ratelimit.hit(
        client,
        f"ratelimit:login:user:{username.lower()}",
        limit=settings.login_attempts_per_minute,
        window_s=60,
        what=f"login attempts for {username!r}",
    )


def _password_gate(request: Request) -> ratelimit.ConcurrencyGate:
    gate: ratelimit.ConcurrencyGate = request.app.state.password_gate
    return gate


@router.post(
    "/auth/login",
    response_model=LoginResponse,
    responses={
        401: {"description": "wrong username or password"},
        429: {"description": "too many attempts for this username or address"},
        503: {"description": "too many password checks at once; retry"},
    },
)
async def login(
    body: LoginRequest,
    request: Request,
    response: Response,
    db: SessionDep,
    settings: SettingsDep,
    redis_client: RedisDep,
) -> LoginResponse:
    client_ip = request.client.host if request.client else None
    await run_in_threadpool(
        _count_password_attempt, redis_client, settings, body.username, client_ip
    )
    async with _password_gate(request).slot():
        user = await run_in_threadpool(service.authenticate, db, body.username, body.password)
    if user is None:
        raise NotAuthenticated("wrong username or password")
    token, csrf = await run_in_threadpool(
        lambda: service.open_session(
            db,
            user,
            ttl_s=settings.session_ttl_s,
            user_agent=request.headers.get("user-agent", ""),
        )
    )
    common = {
        "max_age": settings.session_ttl_s,
        "samesite": "lax",
        "secure": settings.cookie_secure,
    }
    response.set_cookie(SESSION_COOKIE, token, httponly=True, path="/", **common)  # type: ignore[arg-type]
    # Readable by the page's script so it can echo it in X-CSRF-Token (double submit).
    response.set_cookie(CSRF_COOKIE, csrf, httponly=False, path="/", **common)  # type: ignore[arg-type]
    return LoginResponse(user=UserPublic.model_validate(user), csrf_token=csrf)


@router.post("/auth/logout", status_code=204)
def logout(
    principal: AnyUser, db: SessionDep, redis_client: RedisDep, response: Response
) -> Response:
    if principal.session is not None:
        service.revoke_session(db, principal.session)
        revocation.announce(
            db,
            redis_client,
            principal.user.id,
            reason="logged out",
            session_id=principal.session.id,
        )
    response.status_code = 204
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    return response


@router.get("/auth/me", response_model=UserPublic)
def me(principal: AnyUser) -> UserPublic:
    return UserPublic.model_validate(principal.user)


@router.get("/auth/tokens", response_model=list[ApiTokenPublic])
def my_tokens(principal: AnyUser, db: SessionDep) -> list[ApiTokenPublic]:
    return [
        ApiTokenPublic.model_validate(t) for t in service.list_api_tokens(db, principal.user.id)
    ]


@router.post(
    "/auth/password",
    response_model=PasswordChanged,
    responses={
        429: {"description": "too many attempts for this username or address"},
        503: {"description": "too many password checks at once; retry"},
    },
)
async def change_password(
    body: PasswordChange,
    principal: AnyUser,
    request: Request,
    db: SessionDep,
    settings: SettingsDep,
    redis_client: RedisDep,
) -> PasswordChanged:
    """Change your own password.

    Your other browser sessions and all your API tokens (the calling one too) are revoked,
    and their open sockets closed; the session that made the call stays signed in.
    """
    user = principal.user
    client_ip = request.client.host if request.client else None
    await run_in_threadpool(
        _count_password_attempt, redis_client, settings, user.username, client_ip
    )
    keep = principal.session.id if principal.session is not None else None
    async with _password_gate(request).slot():
        sessions, tokens = await run_in_threadpool(
            lambda: service.change_password(
                db,
                user,
                current=body.current_password,
                new=body.new_password,
                keep_session_id=keep,
            )
        )
    revocation.announce(
        db,
        redis_client,
        user.id,
        reason="the password was changed",
        every=True,
        except_session_id=keep,
    )
    return PasswordChanged(revoked_sessions=sessions, revoked_tokens=tokens)


@router.post(
    "/auth/tokens",
    response_model=ApiTokenCreated,
    status_code=201,
    responses={
        404: {"description": "no user with that user_id"},
        409: {"description": "the owner holds the most active tokens allowed"},
    },
)
def create_token(
    body: ApiTokenCreate, principal: AnyUser, db: SessionDep, settings: SettingsDep
) -> ApiTokenCreated:
    """Create an API token, optionally expiring (``expires_in_days`` or ``expires_at``).

    409 when the owner already holds ``DFACTORY_API_TOKENS_PER_USER`` active tokens.
    """
    owner = principal.user
    if body.user_id is not None and body.user_id != owner.id:
        if Role.admin.value not in owner.roles:
            raise Forbidden("only admins create tokens for other users")
        owner = service.get_user(db, body.user_id)
    raw, token = service.create_api_token(
        db, owner, body.name, expires_at=body.expiry(), cap=settings.api_tokens_per_user
    )
    return ApiTokenCreated.model_validate(
        {**ApiTokenPublic.model_validate(token).model_dump(), "token": raw}
    )


@router.delete("/auth/tokens/{token_id}", response_model=ApiTokenPublic)
def revoke_token(
    token_id: DbId, principal: AnyUser, db: SessionDep, redis_client: RedisDep
) -> ApiTokenPublic:
    token = service.revoke_api_token(db, token_id, actor=principal.user)
    revocation.announce(
        db, redis_client, token.user_id, reason="the API token was revoked", token_id=token.id
    )
    return ApiTokenPublic.model_validate(token)


@router.get("/users", response_model=UsersPublic)
def list_users(_: AdminOnly, db: SessionDep, page: Page) -> UsersPublic:
    users, total = service.list_users(db, limit=page.limit, offset=page.offset)
    return UsersPublic(items=[UserPublic.model_validate(u) for u in users], total=total)


@router.post(
    "/users",
    response_model=UserPublic,
    status_code=201,
    responses={409: {"description": "the username is taken"}},
)
def create_user(body: UserCreate, _: AdminOnly, db: SessionDep) -> UserPublic:
    user = service.create_user(
        db,
        username=body.username,
        password=body.password,
        roles=[r.value for r in body.roles],
        display_name=body.display_name,
    )
    return UserPublic.model_validate(user)


@router.get("/users/{user_id}", response_model=UserPublic)
def get_user(user_id: DbId, _: AdminOnly, db: SessionDep) -> UserPublic:
    return UserPublic.model_validate(service.get_user(db, user_id))


@router.patch("/users/{user_id}", response_model=UserPublic)
def update_user(
    user_id: DbId, body: UserUpdate, principal: AdminOnly, db: SessionDep, redis_client: RedisDep
) -> UserPublic:
    """Deactivating a user revokes all their sessions and tokens (reactivating revives
    none); setting a password revokes them too, but the calling admin's own session."""
    own = principal.session is not None and principal.user.id == user_id
    keep = principal.session.id if own and principal.session is not None else None
    user = service.update_user(
        db,
        service.get_user(db, user_id),
        roles=[r.value for r in body.roles] if body.roles is not None else None,
        is_active=body.is_active,
        display_name=body.display_name,
        password=body.password,
        keep_session_id=keep,
    )
    if body.is_active is False:
        reason = "the account was deactivated"
        revocation.announce(db, redis_client, user.id, reason=reason, every=True)
    elif body.password is not None:
        reason = "the password was reset"
        revocation.announce(
            db, redis_client, user.id, reason=reason, every=True, except_session_id=keep
        )
    return UserPublic.model_validate(user)


@router.get("/users/{user_id}/tokens", response_model=list[ApiTokenPublic])
def user_tokens(user_id: DbId, _: AdminOnly, db: SessionDep) -> list[ApiTokenPublic]:
    service.get_user(db, user_id)
    return [ApiTokenPublic.model_validate(t) for t in service.list_api_tokens(db, user_id)]
