"""The viewer's own port: without a ticket the API signed, a client gets a refusal and nothing
else, not one message of the scene."""

from __future__ import annotations

from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from backend.config import DEFAULT_SECRET_KEY, Settings
from viewer import tickets, wire


def _handshake(url: str) -> tuple[int | None, int]:
    """Open ``url`` as viser's client would: (HTTP status of a refusal, messages received)."""
    try:
        ws = connect(url, subprotocols=[wire.subprotocol()], max_size=None, open_timeout=10)  # type: ignore[list-item]
    except InvalidStatus as exc:
        return exc.response.status_code, 0
    received = 0
    with ws:
        try:
            ws.send(wire.camera_message())
            while True:
                ws.recv(timeout=2.0)
                received += 1
        except (ConnectionClosed, TimeoutError):
            pass
    return None, received


def test_a_client_without_a_valid_ticket_gets_no_scene(viewer: str, settings: Settings) -> None:
    robot = "s00-r000"
    # The old built-in secret, which anyone could read in the source: useless now.
    forged = tickets.mint(DEFAULT_SECRET_KEY, robot, 1, "drive")
    expired = tickets.mint(settings.secret_key, robot, 1, "watch", ttl_s=-1)
    for url in (
        f"{viewer}/",
        f"{viewer}/?ticket=",
        f"{viewer}/?ticket=forged.ticket",
        f"{viewer}/?ticket={forged}",
        f"{viewer}/?ticket={expired}",
    ):
        assert _handshake(url) == (403, 0), url
    # The check is in the handshake, not in front of a blank page: a signed ticket still
    # opens the view and the scene comes.
    valid = tickets.mint(settings.secret_key, robot, 1, "watch")
    status, received = _handshake(f"{viewer}/?ticket={valid}")
    assert status is None and received > 0
