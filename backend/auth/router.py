"""Auth endpoints: login/logout, the current user, API tokens and user administration."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response

from backend.auth import service
from backend.auth.dependencies import CSRF_COOKIE, SESSION_COOKIE, AdminOnly, AnyUser
from backend.auth.models import Role
from backend.auth.schemas import (
    ApiTokenCreate,
    ApiTokenCreated,
    ApiTokenPublic,
    LoginRequest,
    LoginResponse,
    UserCreate,
    UserPublic,
    UsersPublic,
    UserUpdate,
)
from backend.dependencies import RedisDep, SessionDep, SettingsDep
from backend.kit import ratelimit
from backend.kit.errors import Forbidden, NotAuthenticated
from backend.kit.pagination import PageParams, page_params

router = APIRouter(prefix="/api", tags=["auth"])
Page = Annotated[PageParams, Depends(page_params)]


@router.post("/auth/login", response_model=LoginResponse)
def login(
    body: LoginRequest,
    request: Request,
    response: Response,
    db: SessionDep,
    settings: SettingsDep,
    redis_client: RedisDep,
) -> LoginResponse:
    client_ip = request.client.host if request.client else "unknown"
    ratelimit.hit(
        redis_client,
        f"ratelimit:login:{client_ip}:{body.username.lower()}",
        limit=settings.login_attempts_per_minute,
        window_s=60,
    )
    user = service.authenticate(db, body.username, body.password)
    if user is None:
        raise NotAuthenticated("wrong username or password")
    token, csrf = service.open_session(
        db, user, ttl_s=settings.session_ttl_s, user_agent=request.headers.get("user-agent", "")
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
def logout(principal: AnyUser, db: SessionDep, response: Response) -> Response:
    if principal.session is not None:
        service.revoke_session(db, principal.session)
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


@router.post("/auth/tokens", response_model=ApiTokenCreated, status_code=201)
def create_token(body: ApiTokenCreate, principal: AnyUser, db: SessionDep) -> ApiTokenCreated:
    owner = principal.user
    if body.user_id is not None and body.user_id != owner.id:
        if Role.admin.value not in owner.roles:
            raise Forbidden("only admins create tokens for other users")
        owner = service.get_user(db, body.user_id)
    raw, token = service.create_api_token(db, owner, body.name)
    return ApiTokenCreated.model_validate(
        {**ApiTokenPublic.model_validate(token).model_dump(), "token": raw}
    )


@router.delete("/auth/tokens/{token_id}", response_model=ApiTokenPublic)
def revoke_token(token_id: int, principal: AnyUser, db: SessionDep) -> ApiTokenPublic:
    return ApiTokenPublic.model_validate(
        service.revoke_api_token(db, token_id, actor=principal.user)
    )


@router.get("/users", response_model=UsersPublic)
def list_users(_: AdminOnly, db: SessionDep, page: Page) -> UsersPublic:
    users, total = service.list_users(db, limit=page.limit, offset=page.offset)
    return UsersPublic(items=[UserPublic.model_validate(u) for u in users], total=total)


@router.post("/users", response_model=UserPublic, status_code=201)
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
def get_user(user_id: int, _: AdminOnly, db: SessionDep) -> UserPublic:
    return UserPublic.model_validate(service.get_user(db, user_id))


@router.patch("/users/{user_id}", response_model=UserPublic)
def update_user(user_id: int, body: UserUpdate, _: AdminOnly, db: SessionDep) -> UserPublic:
    user = service.update_user(
        db,
        service.get_user(db, user_id),
        roles=[r.value for r in body.roles] if body.roles is not None else None,
        is_active=body.is_active,
        display_name=body.display_name,
        password=body.password,
    )
    return UserPublic.model_validate(user)


@router.get("/users/{user_id}/tokens", response_model=list[ApiTokenPublic])
def user_tokens(user_id: int, _: AdminOnly, db: SessionDep) -> list[ApiTokenPublic]:
    service.get_user(db, user_id)
    return [ApiTokenPublic.model_validate(t) for t in service.list_api_tokens(db, user_id)]
