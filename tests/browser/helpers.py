"""Steps the browser tests share: signing in, recording episodes, reading pixels and frames."""

from __future__ import annotations

import contextlib
import io
import socket
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from playwright.sync_api import Browser, FrameLocator, Page
from sqlalchemy.orm import Session

from backend.episodes.ingest import apply_event
from tests.factories import PASSWORD
from tests.services import ApiServer
from viewer import wire

VIEWPORT = {"width": 1366, "height": 768}  # the most common laptop screen


def log_in(browser: Browser, api: ApiServer | str, username: str) -> Page:
    """A fresh browser context signed in as ``username`` through the landing page's form
    of ``api`` (or of the base URL given)."""
    base = api if isinstance(api, str) else api.url
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.goto(f"{base}/")
    page.fill("input[name=username]", username)
    page.fill("input[name=password]", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_function("() => document.querySelector('#who')?.textContent")
    return page


def join_queue(page: Page, robot_id: str = "s00-r000") -> None:
    """On Tutor home: join the queue once the page is wired, and wait for ``robot_id``."""
    page.wait_for_url("**/tutor")
    page.locator("#queue-status[data-status]").wait_for()  # the form's handler is attached
    page.click("#btn-join")
    page.locator(f"#robot-name:text-is('{robot_id}')").wait_for(timeout=15_000)


def record_episode(
    db: Session,
    storage_dir: Path,
    tutor_id: int | None,
    outcome: str,
    success_detected: bool,
    robot_id: str = "s00-r000",
    task: str = "pick_place",
) -> str:
    """Register a finished episode the way the fleet's events do; returns its id."""
    episode_id = uuid.uuid4().hex
    body: dict[str, Any] = {
        "episode_id": episode_id,
        "robot_id": robot_id,
        "task": task,
        "seed": 0,
        "tutor_id": tutor_id,
        "mode": "teleop",
        "started_at": time.time() - 20.0,
    }
    apply_event(db, storage_dir, "episode_started", body)
    finished = {
        **body,
        "outcome": outcome,
        "success_detected": success_detected,
        "ended_at": time.time(),
    }
    apply_event(db, storage_dir, "episode_finished", finished)
    db.commit()
    return episode_id


def close_viewer_notice(view: FrameLocator, page: Page) -> None:
    """Headless Chromium renders in software; viser says so in a notice that covers the view."""
    notice = view.locator(".mantine-Notification-root button")
    if notice.count():
        notice.first.click()
        page.wait_for_timeout(500)


def screenshot_rgb(page: Page, selector: str) -> np.ndarray:
    """(H, W, 3) uint8 pixels of one element as drawn on screen."""
    png = page.locator(selector).screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


class FlakyLink:
    """A TCP relay in front of the API that the test can cut, like a network that drops.

    ``cut()`` closes every relayed connection and refuses new ones until ``restore()``; the
    browser sees its sockets die as it would on a lost network (Chromium's offline mode
    leaves open WebSockets alone).
    """

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.down = threading.Event()
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return  # closed
            if self.down.is_set():
                client.close()
                continue
            upstream = socket.create_connection(("127.0.0.1", self.target_port))
            with self._lock:
                self._open.update((client, upstream))
            for src, dst in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(src, dst), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while chunk := src.recv(65536):
                dst.sendall(chunk)
        for sock in (src, dst):
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
            with self._lock:
                self._open.discard(sock)

    def cut(self) -> None:
        self.down.set()
        with self._lock:
            for sock in list(self._open):
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)

    def restore(self) -> None:
        self.down.clear()

    def close(self) -> None:
        self.cut()
        self.listener.close()


def scene_messages(frame: bytes) -> list[dict[str, Any]]:
    """The viser messages of one server → client frame, numpy arrays in place (flat: the
    wire carries no shapes).

    Frames are ``[msgpack length][compressed length][zstd(msgpack)]`` then the binary
    buffers, each 8-byte aligned, whose lengths the msgpack body lists.
    """
    body = wire.decode_frame(frame)
    offset = 16 + int.from_bytes(frame[8:16], "little")
    buffers = []
    for length in body.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(frame[offset : offset + length])
        offset += length

    def resolve(value: Any) -> Any:
        if isinstance(value, dict):
            if "__binary_index" in value and "dtype" in value:
                return np.frombuffer(buffers[value["__binary_index"]], dtype=value["dtype"])
            return {k: resolve(v) for k, v in value.items()}
        if isinstance(value, list):
            return [resolve(v) for v in value]
        return value

    return [resolve(m) for m in body.get("messages", ())]
