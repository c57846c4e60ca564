"""Request and response bodies of the auth endpoints."""

from __future__ import annotations

import datetime as dt

from pydantic import Field

from backend.auth.models import Role
from backend.kit.schemas import ReadSchema, WriteSchema

USERNAME_PATTERN = r"^[a-zA-Z0-9_.-]{2,64}$"


class LoginRequest(WriteSchema):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=256)


class UserPublic(ReadSchema):
    id: int
    username: str
    display_name: str
    roles: list[Role]
    is_active: bool
    created_at: dt.datetime


class UsersPublic(ReadSchema):
    items: list[UserPublic]
    total: int


class LoginResponse(ReadSchema):
    user: UserPublic
    csrf_token: str


class UserCreate(WriteSchema):
    username: str = Field(pattern=USERNAME_PATTERN, description="2-64 of a-z A-Z 0-9 _ . -")
    password: str = Field(min_length=8, max_length=256)
    roles: list[Role] = Field(min_length=1)
    display_name: str = Field(default="", max_length=128)


class UserUpdate(WriteSchema):
    roles: list[Role] | None = Field(default=None, min_length=1)
    is_active: bool | None = None
    display_name: str | None = Field(default=None, max_length=128)
    password: str | None = Field(default=None, min_length=8, max_length=256)


class ApiTokenCreate(WriteSchema):
    name: str = Field(min_length=1, max_length=128)
    user_id: int | None = Field(default=None, description="admins may create tokens for others")


class ApiTokenPublic(ReadSchema):
    id: int
    user_id: int
    name: str
    prefix: str
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None


class ApiTokenCreated(ApiTokenPublic):
    token: str = Field(description="the secret; shown only in this response")
