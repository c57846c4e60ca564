"""Bad input on every WebSocket the API serves: the tutor socket (``/api/teleop/ws``, which
supervisors also drive taken-over robots through) and the 3D view (``/viewer/{robot_id}``).

Malformed JSON, wrong types, NaN and infinities, oversized and binary frames, invalid UTF-8
and floods, from a fixed corpus and from hypothesis: each refused message is answered with
an ``error`` (docs/protocol.md) and the socket stays open, or the socket is closed with a
documented code (1007 invalid UTF-8, 1009 a frame over the server's limit; on the 3D view
1003 a text frame, 1007 bytes that are no viewer message). Neither the API nor the viewer
process logs an error or a traceback, and another session on the same kind of socket keeps
working all along.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy.orm import Session
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from backend.config import Settings
from tests.backend.teleop.tutor import Tutor
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

# Frames past this size are closed by the server (uvicorn's default limit) with 1009.
SERVER_MAX_FRAME_BYTES = 16 * 1024 * 1024
REPLY_KINDS = {"error", "pong", "queue", "assigned", "state", "episode", "released"}
TELEOP_TYPES = ["join", "leave", "start", "release", "discard", "subtask", "finish", "ping"]
TELEOP_TYPES += ["command", "teleport", ""]


class ServerErrors(logging.Handler):
    """Every record of level WARNING or above the API process logs (uvicorn's included)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def lines(self) -> list[str]:
        """The records of level ERROR or above."""
        return [f"{r.name}: {r.getMessage()}" for r in self.records if r.levelno >= logging.ERROR]


@pytest.fixture()
def server_errors(api: ApiServer) -> Iterator[ServerErrors]:
    handler = ServerErrors()
    # uvicorn's loggers do not propagate to the root logger: listen on both.
    loggers = [logging.getLogger(), logging.getLogger("uvicorn")]
    for logger in loggers:
        logger.addHandler(handler)
    yield handler
    for logger in loggers:
        logger.removeHandler(handler)


@pytest.fixture()
def viewer_log(settings: Settings, redis_client: redis.Redis, tmp_path: Path) -> Iterator[Path]:
    """A real ``dfactory viewer`` process beside the API and the fleet; yields the file its
    stderr goes to."""
    from tests.viewer.process import viewer_process

    log = tmp_path / "viewer.stderr"
    with log.open("wb") as stderr, viewer_process(settings, redis_client, stderr=stderr):
        yield log


class Driver(threading.Thread):
    """A tutor driving its robot at 30 Hz on a socket of its own while the fuzz runs: it
    records when states reflecting its commands arrive, and any error it is sent."""

    def __init__(self, tutor: Tutor, *, moving: bool = False) -> None:
        super().__init__(daemon=True)
        self.tutor = tutor
        self.moving = moving
        self.reflected_at: list[float] = []
        self.errors: list[dict[str, Any]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        seen, k = -1, 0
        while not self.stop.is_set():
            k += 1
            # Up and down by 8 cm when moving, so a view of the robot sees it move.
            dz = (0.002 if (k // 40) % 2 == 0 else -0.002) if self.moving else 0.0
            self.tutor.command(kind="delta", dpos=[[0.0, 0.0, dz], [0.0, 0.0, 0.0]])
            deadline = time.monotonic() + 1 / 30
            while (left := deadline - time.monotonic()) > 0:
                try:
                    message = json.loads(self.tutor.ws.recv(timeout=left))
                except TimeoutError:
                    break
                if message["type"] == "state" and message["seq"] > seen:
                    seen = message["seq"]
                    self.reflected_at.append(time.monotonic())
                elif message["type"] == "error":
                    self.errors.append(message)

    def longest_gap_s(self, since: float) -> float:
        times = [since, *(t for t in self.reflected_at if t >= since), time.monotonic()]
        return max(b - a for a, b in itertools.pairwise(times))


class Fuzzer:
    """A tutor socket that sends one frame at a time and collects what the server answers,
    up to the ``pong`` of a ping sent right after it."""

    def __init__(self, api: ApiServer, token: str) -> None:
        self.tutor = Tutor(api.url, token)
        self.ws: ClientConnection = self.tutor.ws
        self.pings = 0

    def answers(self, frame: str | bytes, *, text: bool | None = None) -> list[dict[str, Any]]:
        """Send `frame` (bytes as a text frame when `text`), then what came back until the
        server answered the next ping; every reply is a protocol message."""
        self.ws.send(frame, text=text)
        return self.sync()

    def sync(self, timeout_s: float = 10.0) -> list[dict[str, Any]]:
        """What came back until the server answered a ping sent now. The ping is sent again
        every half second: after a flood, the outbox may have dropped its answer."""
        self.pings += 1
        marker = -float(self.pings)
        ping = json.dumps({"type": "ping", "t_client": marker})
        replies: list[dict[str, Any]] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.ws.send(ping)
            resend_at = time.monotonic() + 0.5
            while (left := resend_at - time.monotonic()) > 0:
                try:
                    message = json.loads(self.ws.recv(timeout=left))
                except TimeoutError:
                    break
                assert isinstance(message, dict) and message.get("type") in REPLY_KINDS, message
                if message["type"] == "pong" and message["t_client"] == marker:
                    return replies
                if message["type"] != "state":
                    replies.append(message)
        raise AssertionError(f"no pong within {timeout_s} s; the socket stopped answering")

    def codes(self, frame: str | bytes, *, text: bool | None = None) -> list[str]:
        return [m["code"] for m in self.answers(frame, text=text) if m["type"] == "error"]


def _command(**fields: Any) -> str:
    return json.dumps({"type": "command", "seq": 1, "t_client": 0.0, **fields})


# (frame, the error code it must get); each refused frame changes nothing.
REFUSED: list[tuple[str | bytes, str]] = [
    ("{", "invalid_message"),
    ("", "invalid_message"),
    ("not json at all", "invalid_message"),
    ("null", "invalid_message"),
    ("[]", "invalid_message"),
    ("42", "invalid_message"),
    ('"ping"', "invalid_message"),
    ("{}", "invalid_message"),
    ('{"type": 7}', "invalid_message"),
    ('{"type": null}', "invalid_message"),
    ('{"type": "teleport"}', "invalid_message"),
    ('{"type": "\\ud800"}', "invalid_message"),  # a lone surrogate, escaped
    ('{"type": "ping"} trailing', "invalid_message"),
    ("\ufeff" + '{"type": "ping"}', "invalid_message"),
    ('{"type": "ping", "t_client": NaN}', "invalid_message"),
    ('{"type": "ping", "t_client": Infinity}', "invalid_message"),
    ('{"type": "ping", "t_client": -Infinity}', "invalid_message"),
    ('{"type": "ping", "t_client": 1e999}', "invalid_message"),
    ('{"type": "ping", "t_client": "now"}', "invalid_message"),
    ('{"type": "ping", "extra": 1}', "invalid_message"),
    ('{"type": "join", "tasks": "pick_place"}', "invalid_message"),
    ('{"type": "join", "tasks": [1, 2]}', "invalid_message"),
    ('{"type": "join", "tasks": [["pick_place"]]}', "invalid_message"),
    ('{"type": "finish", "outcome": "maybe"}', "invalid_message"),
    ('{"type": "finish"}', "invalid_message"),
    ('{"type": "subtask", "name": 5}', "invalid_message"),
    (json.dumps({"type": "subtask", "name": "x" * 65}), "invalid_message"),
    ("[" * 5000 + "]" * 5000, "invalid_message"),
    ('{"a":' * 2000 + "1" + "}" * 2000, "invalid_message"),
    (_command(kind="target"), "invalid_message"),
    (_command(kind="warp", pos=[[0, 0, 0], [0, 0, 0]]), "invalid_message"),
    (_command(kind="target", pos=[[1, 2], [3, 4]]), "invalid_message"),
    (_command(kind="target", pos=[[1, 2, 3]]), "invalid_message"),
    (_command(kind="target", pos="up"), "invalid_message"),
    (_command(kind="target", gripper=[2, 1]), "invalid_message"),
    (_command(kind="target", gripper=[True, "open"]), "invalid_message"),
    (_command(kind="target", quat=[[0, 0, 0, 0], [1, 0, 0, 0]]), "invalid_message"),
    (_command(kind="target", quat=[[1e-300, 0, 0, 0], [1, 0, 0, 0]]), "invalid_message"),
    (_command(kind="delta"), "invalid_message"),
    (
        _command(kind="delta", dpos=[[0, 0, 0], [0, 0, 0]], pos=[[0, 0, 0], [0, 0, 0]]),
        "invalid_message",
    ),
    (_command(kind="hand", hand_pos=[[0, 0, 0], [0, 0, 0]]), "invalid_message"),
    (
        '{"type":"command","seq":1,"t_client":0,"kind":"delta","dpos":[[NaN,0,0],[0,0,0]]}',
        "invalid_message",
    ),
    (
        '{"type":"command","seq":1,"t_client":0,"kind":"delta","dpos":[[1e999,0,0],[0,0,0]]}',
        "invalid_message",
    ),
    ('{"type":"command","seq":-1,"t_client":0,"kind":"target","gripper":[1,1]}', "invalid_message"),
    (
        '{"type":"command","seq":1e400,"t_client":0,"kind":"target","gripper":[1,1]}',
        "invalid_message",
    ),
    (
        '{"type":"command","seq":' + "9" * 400 + ',"t_client":0,"kind":"target","gripper":[1,1]}',
        "invalid_message",
    ),
    (
        '{"type":"command","seq":"one","t_client":0,"kind":"target","gripper":[1,1]}',
        "invalid_message",
    ),
    (json.dumps({"type": "join", "tasks": ["x" * 20_000]}), "too_large"),
    ("é" * (8 * 1024 + 1), "too_large"),  # under 16 KiB of characters, over 16 KiB of UTF-8
    ("x" * (2 * 1024 * 1024), "too_large"),
    (b"\x00\xff\x93", "binary_not_supported"),
    (b'{"type": "ping"}', "binary_not_supported"),
    (b"", "binary_not_supported"),
]


# Frames that pass validation with content a careless handler trips over.
ODD_BUT_VALID = [
    '{"type": "subtask", "name": "\\ud800"}',
    '{"type": "subtask", "name": "\\u0000"}',
    '{"type": "join", "tasks": ["\\ud800"]}',
    '{"type": "join", "tasks": ["\\u0000", ""]}',
    json.dumps({"type": "join", "tasks": [f"task-{k}" for k in range(1000)]}),
    '{"type": "ping", "t_client": 1e308}',
    '{"type": "ping", "t_client": -0.0}',
]


def _fuzz_values() -> st.SearchStrategy[Any]:
    """JSON-like values, floats with NaN and infinities, strings with surrogates."""
    leaves = (
        st.none()
        | st.booleans()
        | st.integers(min_value=-(2**70), max_value=2**70)
        | st.floats(allow_nan=True, allow_infinity=True)
        | st.text(max_size=20)
    )
    return st.recursive(
        leaves,
        lambda inner: (
            st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
        ),
        max_leaves=12,
    )


def _fuzz_messages() -> st.SearchStrategy[dict[str, Any]]:
    """Objects whose ``type`` is mostly a real one, with fields of the protocol and others."""
    fields = st.sampled_from(
        [
            *("tasks", "name", "outcome", "t_client", "seq", "kind", "pos", "quat", "gripper"),
            *("active", "dpos", "hand_pos", "hand_quat", "clutch", "junk"),
        ]
    )
    return st.builds(
        lambda kind, body: {"type": kind, **body},
        st.sampled_from(TELEOP_TYPES) | _fuzz_values(),
        st.dictionaries(fields, _fuzz_values(), max_size=5),
    )


def _encode(message: dict[str, Any]) -> str:
    # allow_nan: NaN and infinities go out as the bare words NaN, Infinity, as some clients send.
    return json.dumps(message, allow_nan=True)


def _tutor(db: Session, api: ApiServer, *roles: str) -> tuple[Tutor, str]:
    token = token_for(db, make_user(db, *(roles or ("tutor",))))
    return Tutor(api.url, token), token


@pytest.mark.slow
def test_the_tutor_socket_refuses_bad_input_and_other_tutors_keep_driving(
    api: ApiServer,
    db: Session,
    fleet: subprocess.Popen[bytes],
    server_errors: ServerErrors,
) -> None:
    driving, _ = _tutor(db, api)
    driving.send(type="join", tasks=["pick_place"])
    driving.wait_for("assigned")
    driving.send(type="start")
    driving.wait_for("state", state="teleop")
    driver = Driver(driving)
    driver.start()
    fuzz_started = time.monotonic()
    fuzzer = Fuzzer(api, token_for(db, make_user(db, "tutor")))
    try:
        # Without a robot, then with one (commands that pass validation reach the shard).
        for _phase in ("queued", "driving"):
            for frame, code in REFUSED:
                text = None if isinstance(frame, str) else False
                assert fuzzer.codes(frame, text=text) == [code], (frame[:80], code)
            if _phase == "queued":
                fuzzer.answers(json.dumps({"type": "join", "tasks": ["pick_place"]}))
                fuzzer.tutor.wait_for("assigned")
                fuzzer.answers('{"type": "start"}')
                fuzzer.tutor.wait_for("state", state="teleop")

        # Valid but extreme commands: the shard clamps them, and the robot keeps answering.
        huge = [[1e30, -1e30, 1e300], [-1e308, 1e308, 0.0]]
        for fields in (
            {"kind": "target", "pos": huge, "t_client": -1e308},
            {"kind": "delta", "dpos": huge},
            {
                "kind": "hand",
                "hand_pos": huge,
                "hand_quat": [[1e300, 1e300, 0, 0], [0, 0, 1e-5, 0]],
            },
            {"kind": "target", "quat": [[1e308, 1e308, 1e308, 1e308], [0, 1, 0, 0]]},
        ):
            fuzzer.tutor.seq += 1
            assert fuzzer.codes(_command(**{"seq": fuzzer.tutor.seq, **fields})) == []
        seq = fuzzer.tutor.command(kind="target", gripper=[1, 1])
        fuzzer.tutor.wait_for("state", seq=seq)

        # Floods: refused frames, pings, commands past the rate limit; the outbox drops the
        # answers past its depth, the socket stays open.
        for _ in range(400):
            fuzzer.ws.send("{")
        for _ in range(200):
            fuzzer.ws.send('{"type": "ping", "t_client": 1}')
        fuzzer.sync(timeout_s=30.0)
        for _ in range(400):
            fuzzer.tutor.command(kind="target", gripper=[1, 1])
        flood = fuzzer.sync(timeout_s=30.0)
        assert "rate_limited" in {m.get("code") for m in flood}
        fuzzer.tutor.seq += 1

        # Frames that pass validation with odd content: answered, or acted on, never a crash.
        for frame in ODD_BUT_VALID:
            fuzzer.answers(frame)

        @settings(
            max_examples=150,
            deadline=None,
            database=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
        )
        @given(message=_fuzz_messages())
        def fuzz(message: dict[str, Any]) -> None:
            fuzzer.answers(_encode(message))

        fuzz()
        fuzzer.sync()

        # What no server-side check can answer: the socket is closed with a documented code.
        for frame, code in ((b"\xff\xfe{}", 1007), (b"x" * (SERVER_MAX_FRAME_BYTES + 1), 1009)):
            closing, _ = _tutor(db, api)
            with pytest.raises(ConnectionClosed) as closed:
                closing.ws.send(frame, text=True)
                closing.ws.recv(timeout=10)
                closing.ws.recv(timeout=10)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == code
            closing.close()
    finally:
        driver.stop.set()
        driver.join(timeout=5)
        fuzzer.tutor.close()
        driving.close()
    assert driver.errors == []
    assert driver.longest_gap_s(fuzz_started) < 1.0, "the other tutor's states stalled"
    assert server_errors.lines() == []
    # uvicorn's record of the invalid UTF-8 is one warning line, without a traceback.
    utf8 = [r for r in server_errors.records if "not UTF-8" in r.getMessage()]
    assert [(r.levelno, r.exc_info) for r in utf8] == [(logging.WARNING, None)]


# What the 3D view relays to the viewer process: text, garbage, msgpack of the wrong shape.
# A text frame closes the view with 1003 (viser reads binary msgpack only), a binary frame
# that is no viser message with 1007 (docs/protocol.md).
VIEWER_FRAMES: list[tuple[str | bytes, int]] = [
    ("{", 1003),
    ('{"type": "ping"}', 1003),
    ("", 1003),
    (b"", 1007),
    (b"\x00" * 16, 1007),
    (b"\xff" * 64, 1007),
    (b"\x81\xa4type\xa5bogus", 1007),  # msgpack {"type": "bogus"}
    (b"\x93\x01\x02\x03", 1007),  # msgpack [1, 2, 3]
    (b"\xdd\xff\xff\xff\xff", 1007),  # a msgpack array header claiming 4 billion items
    (b"\xc1", 1007),  # a byte msgpack never uses
    (bytes(range(256)) * 4096, 1007),  # 1 MiB
]


@pytest.mark.slow
def test_the_3d_view_survives_bad_frames_and_other_views_keep_updating(
    api: ApiServer,
    db: Session,
    fleet: subprocess.Popen[bytes],
    viewer_log: Path,
    server_errors: ServerErrors,
) -> None:
    from tests.backend.viewer.hand import ViewerHand
    from viewer import wire

    driving, _ = _tutor(db, api)
    driving.send(type="join", tasks=["pick_place"])
    robot = driving.wait_for("assigned")["robot_id"]
    driving.send(type="start")
    driving.wait_for("state", state="teleop")
    driver = Driver(driving, moving=True)
    driver.start()
    url = api.url.replace("http://", "ws://") + f"/viewer/{robot}"
    watcher = ViewerHand(url, token_for(db, make_user(db, "supervisor")))
    fuzz_token = token_for(db, make_user(db, "supervisor"))

    def open_view() -> ClientConnection:
        return connect(
            url,
            additional_headers=bearer(fuzz_token),
            subprotocols=[wire.subprotocol()],  # type: ignore[list-item]
            max_size=None,
            open_timeout=10,
        )

    def close_code(frame: str | bytes) -> int:
        """Send ``frame`` on a view of its own; the code the view is then closed with."""
        view = open_view()
        try:
            view.send(frame)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                view.recv(timeout=deadline - time.monotonic())  # the scene, then the close
        except ConnectionClosed as exc:
            return exc.rcvd.code if exc.rcvd else 1006
        finally:
            view.close()
        raise AssertionError(f"the view stayed open after {frame[:16]!r}")

    started = time.monotonic()
    fuzz = open_view()
    try:
        assert [close_code(frame) for frame, _ in VIEWER_FRAMES] == [c for _, c in VIEWER_FRAMES]
        # Floods: the view closes on the first bad frame, whatever follows it.
        for flood in ([b"\xc1"] * 500, ["{"] * 500):
            fuzz = open_view()
            with contextlib.suppress(ConnectionClosed):
                for frame in flood:
                    fuzz.send(frame)
            with pytest.raises(ConnectionClosed) as flooded:
                while True:
                    fuzz.recv(timeout=10)
            code = flooded.value.rcvd.code if flooded.value.rcvd else 1006
            assert code == (1007 if isinstance(flood[0], bytes) else 1003)
        fuzz.close()
        fuzz = open_view()
        with pytest.raises(ConnectionClosed) as too_big:
            fuzz.send(b"x" * (SERVER_MAX_FRAME_BYTES + 1))
            fuzz.recv(timeout=10)
            fuzz.recv(timeout=10)
        assert too_big.value.rcvd is not None and too_big.value.rcvd.code == 1009
        time.sleep(1.0)
        fuzz_s = time.monotonic() - started
        moves = [t for t in watcher.moves if t >= started]
        assert watcher.closed is None, f"the other view was closed: {watcher.closed}"
    finally:
        driver.stop.set()
        driver.join(timeout=5)
        watcher.close()
        fuzz.close()
        driving.close()
    assert len(moves) >= 10 * fuzz_s, f"the other view saw {len(moves)} moves in {fuzz_s:.1f} s"
    assert driver.errors == []
    assert server_errors.lines() == []
    # The viewer process refused each bad frame with a warning line, never a traceback.
    logged = viewer_log.read_text()
    assert "Traceback" not in logged and "connection handler failed" not in logged, logged
    assert "on a frame it cannot read" in logged
