"""Who may call what: every route the app serves against a role table written by hand.

The tables below are the specification, not a copy of the guards: a route declared with the
wrong roles fails here, and a route added without a row here fails too, so each new route's
roles are chosen on purpose. Each role calls each route over HTTP (or opens each WebSocket)
with its own API token, against the real API, Redis and a real viewer process.
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Iterator

import httpx
import pytest
import redis
from fastapi import FastAPI
from fastapi.routing import APIWebSocketRoute
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.routing import BaseRoute, Mount, WebSocketRoute
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from backend.app import create_app
from backend.auth.models import Role, User
from backend.config import Settings
from backend.fleet.models import Task
from backend.fleet.service import ensure_robot
from backend.queue import service as queue_service
from backend.queue.models import TeleopSession
from sim_fleet import bus
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.viewer.process import viewer_process
from viewer import wire

T, L, S, A = Role.tutor, Role.labeler, Role.supervisor, Role.admin
SIGNED_IN = frozenset({T, L, S, A})
ADMINS = frozenset({A})
TUTORS = frozenset({T, A})
SUPERVISORS = frozenset({S, A})
STAFF = frozenset({L, S, A})
VIEWERS = frozenset({T, S, A})  # a tutor only their own robot (the one in ROBOT below)
LABELERS = frozenset({L, A})
TUTORS_AND_SUPERVISORS = frozenset({T, S, A})

# Anyone, signed in or not: load balancers, signing in, the static pages (they hold no data;
# their scripts call the API) and the API's description.
PUBLIC = {
    ("GET", "/api/health"),
    ("POST", "/api/auth/login"),
    ("GET", "/openapi.json"),
    ("GET", "/"),
    ("GET", "/tutor"),
    ("GET", "/teleop"),
    ("GET", "/robots"),
    ("GET", "/robots/{robot_id}"),
    ("GET", "/supervise"),
    ("GET", "/admin"),
    ("GET", "/users"),
    ("GET", "/episodes"),
    ("GET", "/episodes/{episode_id}/replay"),
    ("GET", "/label"),
    ("GET", "/label/episode/{episode_id}"),
    ("GET", "/label/compare"),
    ("GET", "/labelers"),
    ("GET", "/leaderboards"),
    ("GET", "/rewards"),
    ("GET", "/policies"),
    ("GET", "/docs"),
    ("GET", "/redoc"),
    ("GET", "/favicon.ico"),
}

ROLES: dict[tuple[str, str], frozenset[Role]] = {
    # One's own sign-in, password and API tokens.
    ("POST", "/api/auth/logout"): SIGNED_IN,
    ("GET", "/api/auth/me"): SIGNED_IN,
    ("POST", "/api/auth/password"): SIGNED_IN,
    ("GET", "/api/auth/tokens"): SIGNED_IN,
    ("POST", "/api/auth/tokens"): SIGNED_IN,
    ("DELETE", "/api/auth/tokens/{token_id}"): SIGNED_IN,
    # Accounts.
    ("GET", "/api/users"): ADMINS,
    ("POST", "/api/users"): ADMINS,
    ("GET", "/api/users/{user_id}"): ADMINS,
    ("PATCH", "/api/users/{user_id}"): ADMINS,
    ("GET", "/api/users/{user_id}/tokens"): ADMINS,
    # The live fleet (robots, shards, who waits) is for those who run it.
    ("GET", "/api/robots"): SUPERVISORS,
    ("GET", "/api/robots/{robot_id}"): SUPERVISORS,
    ("PATCH", "/api/robots/{robot_id}"): ADMINS,
    ("GET", "/api/shards"): SUPERVISORS,
    ("GET", "/api/queue"): SUPERVISORS,
    # The task catalog and the teleop protocol's schema describe the work to everyone.
    ("GET", "/api/tasks"): SIGNED_IN,
    ("GET", "/api/tasks/{name}"): SIGNED_IN,
    ("GET", "/api/teleop/schema"): SIGNED_IN,
    # A tutor's own place in the queue and robot.
    ("POST", "/api/queue/join"): TUTORS,
    ("GET", "/api/queue/me"): TUTORS,
    ("POST", "/api/queue/leave"): TUTORS,
    ("POST", "/api/teleop/release"): TUTORS,
    # Episodes: everyone reads (a tutor sees only their own); changing them is for admins.
    ("GET", "/api/episodes"): SIGNED_IN,
    ("GET", "/api/episodes/{episode_id}"): SIGNED_IN,
    ("GET", "/api/episodes/{episode_id}/file"): SIGNED_IN,
    ("GET", "/api/episodes/{episode_id}/videos/{camera}"): SIGNED_IN,
    ("DELETE", "/api/episodes/{episode_id}"): ADMINS,
    ("POST", "/api/episodes/{episode_id}/trim"): ADMINS,
    # Replays: the episode's own tutor and staff (the rule of the episode detail); the
    # workcell model is the same for everyone.
    ("GET", "/api/replay/model"): SIGNED_IN,
    ("GET", "/api/episodes/{episode_id}/replay"): SIGNED_IN,
    ("GET", "/api/episodes/{episode_id}/replay/camera/{name}"): SIGNED_IN,
    # Labeling. Rubrics describe the work to everyone (the task catalog carries them);
    # admins write new versions and set targets. Labelers label and use the queue; staff
    # read labels (a labeler others' only once they labeled the item) and QC stats (a
    # labeler only their own row); gold labels are for supervisors to read, admins to set.
    ("GET", "/api/tasks/{task}/rubric"): SIGNED_IN,
    ("POST", "/api/tasks/{task}/rubric"): ADMINS,
    ("GET", "/api/rubrics"): SIGNED_IN,
    ("GET", "/api/rubrics/{rubric_id}"): SIGNED_IN,
    ("GET", "/api/tasks/{task}/label-targets"): STAFF,
    ("PUT", "/api/tasks/{task}/label-targets"): ADMINS,
    ("POST", "/api/episodes/{episode_id}/labels/mcq"): LABELERS,
    ("POST", "/api/episodes/{episode_id}/labels/quality"): LABELERS,
    ("POST", "/api/episodes/{episode_id}/labels/thumbs"): LABELERS,
    ("POST", "/api/episodes/{episode_id}/labels/markers"): LABELERS,
    ("POST", "/api/comparisons"): LABELERS,
    ("GET", "/api/episodes/{episode_id}/labels"): STAFF,
    ("GET", "/api/labels"): STAFF,
    ("GET", "/api/label/queue"): LABELERS,
    ("GET", "/api/label/next"): LABELERS,
    ("POST", "/api/episodes/{episode_id}/gold"): ADMINS,
    ("GET", "/api/episodes/{episode_id}/gold"): SUPERVISORS,
    ("DELETE", "/api/episodes/{episode_id}/gold/{kind}"): ADMINS,
    ("GET", "/api/labelers/stats"): STAFF,
    # Rewards. Staff read the rating ladder (a labeler without the tutors), weights, rewards
    # and reward artifacts; admins write weights. An episode's reward is for staff and the
    # episode's own tutor.
    ("GET", "/api/ratings"): STAFF,
    ("GET", "/api/tasks/{task}/reward-weights"): STAFF,
    ("POST", "/api/tasks/{task}/reward-weights"): ADMINS,
    ("GET", "/api/episodes/{episode_id}/reward"): SIGNED_IN,
    ("GET", "/api/rewards"): STAFF,
    ("GET", "/api/reward-artifacts"): STAFF,
    ("GET", "/api/reward-artifacts/{artifact_id}"): STAFF,
    ("GET", "/api/reward-artifacts/{artifact_id}/files/{name}"): STAFF,
    # Leaderboards: supervisors and admins read every row; a tutor their own tutor rows, a
    # labeler their own labeler row (with everyone's medians, no names).
    ("GET", "/api/leaderboards/tutors"): TUTORS_AND_SUPERVISORS,
    ("GET", "/api/leaderboards/labelers"): STAFF,
    # Jobs spend worker capacity and make the training data: staff read, admins run.
    ("POST", "/api/jobs"): ADMINS,
    ("GET", "/api/jobs"): STAFF,
    ("GET", "/api/jobs/{job_id}"): STAFF,
    ("POST", "/api/jobs/{job_id}/cancel"): ADMINS,
    ("GET", "/api/datasets"): STAFF,
    ("GET", "/api/datasets/{dataset_id}"): STAFF,
    ("GET", "/api/exports/{job_id}/download"): STAFF,
    # Policies: supervisors and admins read the registry and download checkpoints; admins
    # retire and upload.
    ("GET", "/api/policies"): SUPERVISORS,
    ("GET", "/api/policies/compare"): SUPERVISORS,
    ("POST", "/api/policies"): ADMINS,
    ("GET", "/api/policies/{policy_id}"): SUPERVISORS,
    ("GET", "/api/policies/{policy_id}/evaluations"): SUPERVISORS,
    ("GET", "/api/policies/{policy_id}/download"): SUPERVISORS,
    ("POST", "/api/policies/{policy_id}/retire"): ADMINS,
    ("POST", "/api/policies/{policy_id}/deploy"): SUPERVISORS,
    ("POST", "/api/deployments/undeploy"): SUPERVISORS,
    ("GET", "/api/deployments"): SUPERVISORS,
    # Supervision: supervisors and admins see alerts, take robots over and hand them back.
    ("GET", "/api/alerts"): SUPERVISORS,
    ("GET", "/api/supervision/robots"): SUPERVISORS,
    ("GET", "/api/interventions"): SUPERVISORS,
    ("POST", "/api/robots/{robot_id}/takeover"): SUPERVISORS,
    ("POST", "/api/robots/{robot_id}/handback"): SUPERVISORS,
    # Prometheus scrapes with an admin's API token.
    ("GET", "/metrics"): ADMINS,
    # The dashboard: the whole factory (people, jobs) for admins; throughput for those
    # who run the fleet.
    ("GET", "/api/admin/overview"): ADMINS,
    ("GET", "/api/admin/throughput"): SUPERVISORS,
    # The 3D view: the robot's own tutor drives, supervisors and admins watch.
    ("GET", "/api/viewer/{robot_id}"): VIEWERS,
    ("GET", "/viewer/{robot_id}/"): VIEWERS,
}

SOCKETS: dict[str, frozenset[Role]] = {
    # Supervisors drive the robots they take over through it.
    "/api/teleop/ws": TUTORS_AND_SUPERVISORS,
    "/viewer/{robot_id}": VIEWERS,
}

ROBOT = "s00-r000"  # registered in Redis and driven by the tutor of the matrix
MISSING_ID = "999999"  # matches no row, so a permitted DELETE removes nothing of the caller's


def _served(app: FastAPI) -> Iterator[BaseRoute]:
    try:
        from fastapi.routing import iter_route_contexts
    except ImportError:  # FastAPI before included routers were wrapped
        yield from app.routes
        return
    for context in iter_route_contexts(app.routes):
        yield context.route


def _routes(settings: Settings) -> tuple[set[tuple[str, str]], set[str]]:
    """Every (method, path) the app answers over HTTP, and every WebSocket path."""
    http_routes, sockets = set(), set()
    for route in _served(create_app(settings)):
        if isinstance(route, Mount):  # /static: files, no roles
            continue
        if isinstance(route, APIWebSocketRoute | WebSocketRoute):
            sockets.add(route.path)
            continue
        for method in getattr(route, "methods", None) or ():
            if method != "HEAD":
                http_routes.add((method, getattr(route, "path", "")))
    return http_routes, sockets


def _concrete(path: str) -> str:
    path = path.replace("{robot_id}", ROBOT)
    return re.sub(r"\{[^}]+\}", MISSING_ID, path)


def _drive(db: Session, tutor: User) -> None:
    """Give ``tutor`` an active session on ``ROBOT`` (again, after a call that ended it)."""
    db.expire_all()
    if queue_service.active_session(db, tutor.id) is not None:
        return
    ensure_robot(db, ROBOT, 0)
    task = db.scalars(select(Task).order_by(Task.name)).first()
    assert task is not None, "the test database has the built-in tasks"
    db.add(TeleopSession(id=uuid.uuid4().hex, user_id=tutor.id, robot_id=ROBOT, task_id=task.id))
    db.commit()


@pytest.fixture()
def people(db: Session, redis_client: redis.Redis) -> dict[Role, tuple[User, str]]:
    """One user and API token per role; the tutor drives ``ROBOT``, which is registered."""
    redis_client.hset(bus.ROBOTS_KEY, ROBOT, bus.encode_registry_entry(0, "teleop", None))
    users = {role: make_user(db, role.value) for role in Role}
    _drive(db, users[T])
    return {role: (user, token_for(db, user)) for role, user in users.items()}


@pytest.fixture()
def viewer(settings: Settings, redis_client: redis.Redis) -> Iterator[str]:
    with viewer_process(settings, redis_client) as url:
        yield url


def test_the_tables_name_every_route_the_app_serves(settings: Settings) -> None:
    http_routes, sockets = _routes(settings)
    expected = PUBLIC | set(ROLES)
    assert sorted(http_routes - expected) == [], "routes without a row in ROLES or PUBLIC"
    assert sorted(expected - http_routes) == [], "rows for routes the app does not serve"
    assert PUBLIC.isdisjoint(ROLES)
    assert sockets == set(SOCKETS), "WebSocket paths and SOCKETS differ"


def test_each_role_is_refused_exactly_where_the_table_says(
    settings: Settings,
    http: httpx.Client,
    db: Session,
    people: dict[Role, tuple[User, str]],
    viewer: str,
) -> None:
    served, _ = _routes(settings)
    wrong = []
    for method, path in sorted(served):
        allowed = SIGNED_IN if (method, path) in PUBLIC else ROLES[(method, path)]
        url = _concrete(path)
        _drive(db, people[T][0])
        anonymous = http.request(method, url).status_code
        if (method, path) in PUBLIC and anonymous in (401, 403):
            wrong.append(f"{method} {path} anonymous: {anonymous}, expected public")
        if (method, path) not in PUBLIC and anonymous != 401:
            wrong.append(f"{method} {path} anonymous: {anonymous}, expected 401")
        for role, (_, token) in people.items():
            res = http.request(method, url, headers=bearer(token))
            if role in allowed and res.status_code in (401, 403):
                wrong.append(f"{method} {path} as {role}: {res.status_code}, expected allowed")
            elif role not in allowed and res.status_code != 403:
                wrong.append(f"{method} {path} as {role}: {res.status_code}, expected 403")
            elif role not in allowed and res.headers["content-type"].startswith("application/json"):
                assert res.json()["error"]["code"] == "forbidden", f"{method} {path}"
    assert wrong == [], "\n".join(wrong)


def _socket_outcome(url: str, headers: dict[str, str]) -> int | None:
    """The close code of a refused socket, or None when it is served (the teleop socket
    answers a ping, the 3D view sends its scene)."""
    view = "/viewer/" in url
    with connect(
        url,
        additional_headers=headers,
        subprotocols=[wire.subprotocol()] if view else None,  # type: ignore[list-item]
        open_timeout=10,
        max_size=None,
    ) as ws:
        try:
            if view:
                ws.send(wire.camera_message())
                ws.recv(timeout=10)
                return None
            ws.send(json.dumps({"type": "ping", "t_client": 0.0}))
            while json.loads(ws.recv(timeout=10))["type"] != "pong":
                pass
            return None
        except ConnectionClosed:
            return ws.close_code


@pytest.mark.parametrize("path", sorted(SOCKETS))
def test_each_role_opens_exactly_the_sockets_the_table_says(
    api: ApiServer,
    db: Session,
    people: dict[Role, tuple[User, str]],
    viewer: str,
    path: str,
) -> None:
    url = api.url.replace("http://", "ws://") + _concrete(path)
    assert _socket_outcome(url, {}) == 4401, f"{path} without credentials"
    assert _socket_outcome(url, bearer("dft_not-a-token")) == 4401, f"{path} with a bad token"
    for role, (_, token) in people.items():
        expected = None if role in SOCKETS[path] else 4403
        _drive(db, people[T][0])
        assert _socket_outcome(url, bearer(token)) == expected, f"{path} as {role} (header)"
        # Browsers cannot set headers on a WebSocket handshake; scripts may pass ?token=.
        assert _socket_outcome(f"{url}?token={token}", {}) == expected, f"{path} as {role} (query)"
