"""Security headers on every response, and redirects that never send a browser elsewhere."""

from __future__ import annotations

import httpx
import pytest

from kit.security_headers import same_origin_relative


def _policy(response: httpx.Response) -> dict[str, set[str]]:
    """The Content-Security-Policy header as directive → its sources."""
    header = response.headers.get("content-security-policy", "")
    directives = (part.split() for part in header.split(";") if part.strip())
    return {name: set(sources) for name, *sources in directives}


def _assert_hardened(response: httpx.Response) -> None:
    what = f"{response.request.method} {response.request.url.path}"
    assert response.headers.get("x-frame-options") == "SAMEORIGIN", what
    assert response.headers.get("x-content-type-options") == "nosniff", what
    assert response.headers.get("referrer-policy") == "same-origin", what
    assert _policy(response).get("frame-ancestors") == {"'self'"}, what


@pytest.mark.parametrize(
    "path",
    [
        "/",
        "/tutor",
        "/teleop",
        "/robots",
        "/robots/s00-r000",
        "/static/js/api.js",
        "/api/health",
        "/api/auth/me",  # 401
        "/api/no-such-endpoint",  # 404
    ],
)
def test_pages_files_and_api_answers_carry_the_strict_policy(http: httpx.Client, path: str) -> None:
    res = http.get(path)
    _assert_hardened(res)
    policy = _policy(res)
    assert policy["default-src"] == {"'self'"}
    assert policy["script-src"] == {"'self'"}, "no inline or foreign scripts on our pages"
    assert policy["style-src"] == {"'self'"}
    assert policy["object-src"] == {"'none'"}


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_the_api_reference_loads_only_from_this_origin(http: httpx.Client, path: str) -> None:
    res = http.get(path)
    assert res.status_code == 200
    _assert_hardened(res)
    policy = _policy(res)
    assert policy["script-src"] == {"'self'"}
    assert all("http" not in source for sources in policy.values() for source in sources)


def test_the_viewer_frame_may_only_be_embedded_by_this_origin(http: httpx.Client) -> None:
    res = http.get("/viewer/s00-r000/")  # refused (no credentials), still in the frame's shape
    assert res.status_code == 401
    _assert_hardened(res)
    policy = _policy(res)
    assert policy["default-src"] == {"'none'"} and "script-src" not in policy, "no scripts"


@pytest.mark.parametrize(
    ("path", "location"),
    [
        ("/tutor/", "/tutor"),
        ("/robots/s00-r000/", "/robots/s00-r000"),
        ("/teleop/?from=tutor", "/teleop?from=tutor"),
    ],
)
def test_trailing_slash_redirects_stay_on_the_host_the_browser_asked(
    http: httpx.Client, path: str, location: str
) -> None:
    forged = http.get(path, headers={"Host": "evil.example"}, follow_redirects=False)
    assert forged.status_code in (307, 308)
    assert forged.headers["location"] == location, "the forged Host is not echoed"
    _assert_hardened(forged)
    # A browser resolves the relative Location against the real URL and lands on the page.
    landed = http.get(path, follow_redirects=True)
    assert landed.status_code == 200 and landed.url.path == location.split("?")[0]


def _scope(host: str, scheme: str = "http") -> dict[str, object]:
    return {
        "type": "http",
        "scheme": scheme,
        "path": "/",
        "query_string": b"",
        "headers": [(b"host", host.encode())],
        "server": ("127.0.0.1", 8000),
    }


def test_only_redirects_to_the_requested_origin_become_paths() -> None:
    here = _scope("evil.example")
    assert same_origin_relative("http://evil.example/tutor?a=1#x", here) == "/tutor?a=1#x"
    assert same_origin_relative("http://EVIL.example/tutor", here) == "/tutor"
    # Never a scheme-relative path, which a browser would read as another host.
    assert same_origin_relative("http://evil.example//other.example/x", here) == "/other.example/x"
    # Other origins (another host, another scheme) and paths stay as they are.
    assert same_origin_relative("https://evil.example/tutor", here) == "https://evil.example/tutor"
    assert same_origin_relative("http://other.example/", here) == "http://other.example/"
    assert same_origin_relative("/tutor", here) == "/tutor"
