"""Short-lived signed viewer tickets: how the API vouches for a browser to a viewer process.

The API checks the user's session, decides whether they drive or watch a robot and mints a
ticket; the viewer accepts a connection only with a valid ticket (checked in the opening
handshake), so its port is of no use to anyone without the shared secret. A ticket is
``base64url(JSON body).base64url(HMAC)`` with HMAC-SHA256 under a key derived from
``DFACTORY_SECRET_KEY``, which is random per installation unless set (`backend.config`).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import time
from dataclasses import dataclass
from typing import Literal

import orjson

Mode = Literal["drive", "watch"]
MODES: tuple[Mode, ...] = ("drive", "watch")
TICKET_TTL_S = 30.0


class InvalidTicket(ValueError):
    """A ticket that is malformed, forged, expired or for another robot."""


@dataclass(frozen=True)
class Ticket:
    """Who may open which robot's view, and how.

    Attributes:
        robot_id: the robot shown.
        user_id: the user the API authenticated.
        mode: "drive" (the assigned tutor: gizmos relay targets to their page) or "watch".
        expires_at: UNIX time in [s] after which a connection is refused.
    """

    robot_id: str
    user_id: int
    mode: Mode
    expires_at: float


def _key(secret: str) -> bytes:
    # A key of its own, so a viewer ticket can never pass for another signed value.
    return hashlib.sha256(b"dfactory-viewer-ticket\0" + secret.encode()).digest()


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def mint(
    secret: str,
    robot_id: str,
    user_id: int,
    mode: Mode,
    *,
    ttl_s: float = TICKET_TTL_S,
    now_s: float | None = None,
) -> str:
    """A ticket for ``user_id`` to open ``robot_id`` in ``mode``, valid for ``ttl_s`` [s]."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}; expected one of {MODES}")
    expires = (time.time() if now_s is None else now_s) + ttl_s
    body = orjson.dumps({"r": robot_id, "u": user_id, "m": mode, "e": round(expires, 3)})
    signature = hmac.new(_key(secret), body, hashlib.sha256).digest()
    return f"{_b64(body)}.{_b64(signature)}"


def verify(secret: str, ticket: str, *, now_s: float | None = None) -> Ticket:
    """Check a ticket's signature and expiry.

    Raises:
        InvalidTicket: malformed, bad signature, or expired.
    """
    body_text, dot, signature_text = ticket.partition(".")
    if not dot:
        raise InvalidTicket("malformed viewer ticket: expected <body>.<signature>")
    try:
        body, signature = _unb64(body_text), _unb64(signature_text)
    except (ValueError, TypeError) as exc:
        raise InvalidTicket("malformed viewer ticket: not base64url") from exc
    expected = hmac.new(_key(secret), body, hashlib.sha256).digest()
    if not hmac.compare_digest(signature, expected):
        raise InvalidTicket("viewer ticket signature does not match")
    fields = orjson.loads(body)
    parsed = Ticket(
        robot_id=str(fields["r"]),
        user_id=int(fields["u"]),
        mode=fields["m"] if fields["m"] in MODES else "watch",
        expires_at=float(fields["e"]),
    )
    if (time.time() if now_s is None else now_s) > parsed.expires_at:
        raise InvalidTicket("viewer ticket expired; reopen the view")
    return parsed
