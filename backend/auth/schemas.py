"""Request and response bodies of the auth endpoints."""

from __future__ import annotations

import datetime as dt

from pydantic import Field, StrictBool, model_validator

from backend.auth.models import Role
from kit.schemas import DbId, IsoDatetime, ReadSchema, WriteSchema

USERNAME_PATTERN = r"^[a-zA-Z0-9_.-]{2,64}$"
MAX_TOKEN_DAYS = 3650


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
    is_active: StrictBool | None = None
    display_name: str | None = Field(default=None, max_length=128)
    password: str | None = Field(default=None, min_length=8, max_length=256)


class ApiTokenCreate(WriteSchema):
    name: str = Field(min_length=1, max_length=128)
    user_id: DbId | None = Field(default=None, description="admins may create tokens for others")
    expires_in_days: int | None = Field(
        default=None, ge=1, le=MAX_TOKEN_DAYS, description="the token expires after this many days"
    )
    expires_at: IsoDatetime | None = Field(
        default=None, description="the token expires at this time (ISO 8601 with a time zone)"
    )

    @model_validator(mode="after")
    def _one_future_expiry(self) -> ApiTokenCreate:
        if self.expires_in_days is not None and self.expires_at is not None:
            raise ValueError("give expires_in_days or expires_at, not both")
        if self.expires_at is not None:
            if self.expires_at.tzinfo is None:
                raise ValueError("expires_at needs a time zone, e.g. 2027-01-31T18:00:00Z")
            if self.expires_at <= dt.datetime.now(dt.UTC):
                raise ValueError("expires_at must be in the future")
            if self.expires_at > dt.datetime.now(dt.UTC) + dt.timedelta(days=MAX_TOKEN_DAYS):
                raise ValueError(f"expires_at must be within {MAX_TOKEN_DAYS} days")
        return self

    def expiry(self) -> dt.datetime | None:
        """When the new token expires (UTC), or None for never."""
        if self.expires_in_days is not None:
            return dt.datetime.now(dt.UTC) + dt.timedelta(days=self.expires_in_days)
        return self.expires_at.astimezone(dt.UTC) if self.expires_at is not None else None


class ApiTokenPublic(ReadSchema):
    id: int
    user_id: int
    name: str
    prefix: str
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    expires_at: dt.datetime | None
    revoked_at: dt.datetime | None


class ApiTokenCreated(ApiTokenPublic):
    token: str = Field(description="the secret; shown only in this response")


class PasswordChange(WriteSchema):
    current_password: str = Field(min_length=1, max_length=256)
    new_password: str = Field(min_length=8, max_length=256)


class PasswordChanged(ReadSchema):
    revoked_sessions: int = Field(description="your other browser sessions, now logged out")
    revoked_tokens: int = Field(description="your API tokens, now revoked")
