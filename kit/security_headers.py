"""Security headers on every HTTP response, and redirects that never name a forged host.

``SecurityHeaders`` is a pure ASGI middleware. It adds a Content-Security-Policy (the
strict ``DEFAULT_POLICY``, or the policy of the first matching path prefix), and
``X-Frame-Options: SAMEORIGIN``, ``X-Content-Type-Options: nosniff`` and
``Referrer-Policy: same-origin``. A header the response already carries is left alone, so a
route whose page needs a looser policy sets its own.

Redirects to the request's own origin become path-only: Starlette builds the trailing-slash
redirect (``/tutor/`` → ``/tutor``) from the ``Host`` header, so a forged ``Host`` would be
echoed in ``Location``; a relative ``Location`` resolves against the URL the browser really
asked for.
"""

from __future__ import annotations

from collections.abc import Mapping
from urllib.parse import urlsplit

from starlette.datastructures import URL, MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = [
    "API_DOCS_POLICY",
    "DEFAULT_POLICY",
    "SecurityHeaders",
    "content_security_policy",
    "same_origin_relative",
]


def content_security_policy(**directives: str) -> str:
    """A policy header value from directives (``script_src="'self'"`` → ``script-src 'self'``)."""
    return "; ".join(f"{name.replace('_', '-')} {value}" for name, value in directives.items())


# The project's own pages: scripts, styles, workers and frames from this origin only, no
# inline code; the API's JSON answers get it too (harmless, and it covers error pages).
DEFAULT_POLICY = content_security_policy(
    default_src="'self'",
    script_src="'self'",
    style_src="'self'",
    img_src="'self' data:",
    font_src="'self'",
    connect_src="'self'",  # 'self' covers ws:// and wss:// to this host
    worker_src="'self'",
    frame_src="'self'",
    frame_ancestors="'self'",
    object_src="'none'",
    base_uri="'none'",
    form_action="'self'",
)

# The API reference (/docs, /redoc): scripts from this origin only, but ReDoc injects its
# styles and starts its search worker from a blob: URL.
API_DOCS_POLICY = content_security_policy(
    default_src="'self'",
    script_src="'self'",
    style_src="'self' 'unsafe-inline'",
    img_src="'self' data:",
    font_src="'self' data:",
    connect_src="'self'",
    worker_src="'self' blob:",
    frame_ancestors="'self'",
    object_src="'none'",
    base_uri="'none'",
    form_action="'self'",
)

FIXED_HEADERS = {
    "X-Frame-Options": "SAMEORIGIN",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "same-origin",
}


class SecurityHeaders:
    """ASGI middleware: security headers on HTTP responses, same-origin redirects made relative.

    Args:
        app: the ASGI application to wrap.
        policies: path prefix → Content-Security-Policy for the paths under it (a prefix
            matches itself and everything below ``prefix/``); other paths get ``policy``.
        policy: the Content-Security-Policy of every other path.
    """

    def __init__(
        self, app: ASGIApp, policies: Mapping[str, str] | None = None, policy: str = DEFAULT_POLICY
    ) -> None:
        self.app = app
        self.policies = dict(policies or {})
        self.policy = policy

    def policy_for(self, path: str) -> str:
        for prefix, policy in self.policies.items():
            base = prefix.rstrip("/")
            if path == base or path.startswith(base + "/"):
                return policy
        return self.policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        policy = self.policy_for(scope["path"])

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers.setdefault("Content-Security-Policy", policy)
                for name, value in FIXED_HEADERS.items():
                    headers.setdefault(name, value)
                location = headers.get("location")
                if location is not None and 300 <= message["status"] < 400:
                    headers["location"] = same_origin_relative(location, scope)
            await send(message)

        await self.app(scope, receive, send_with_headers)


def same_origin_relative(location: str, scope: Scope) -> str:
    """``location`` as a path if it points at the origin the request named, else unchanged.

    The path never starts with ``//``: a browser would read that as another host.
    """
    target = urlsplit(location)
    here = URL(scope=scope)
    if target.scheme != here.scheme or target.netloc.lower() != here.netloc.lower():
        return location
    relative = "/" + target.path.lstrip("/")
    if target.query:
        relative += "?" + target.query
    if target.fragment:
        relative += "#" + target.fragment
    return relative
