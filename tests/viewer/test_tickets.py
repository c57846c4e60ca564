"""Viewer tickets: what the viewer accepts and what it refuses."""

from __future__ import annotations

import pytest

from viewer.tickets import InvalidTicket, mint, verify

SECRET = "test-secret"


def test_a_ticket_names_the_robot_user_and_mode_until_it_expires() -> None:
    ticket = mint(SECRET, "s00-r001", 7, "drive", ttl_s=30, now_s=1000.0)
    parsed = verify(SECRET, ticket, now_s=1029.0)
    assert (parsed.robot_id, parsed.user_id, parsed.mode) == ("s00-r001", 7, "drive")
    with pytest.raises(InvalidTicket, match="expired"):
        verify(SECRET, ticket, now_s=1031.0)


def test_forged_or_mangled_tickets_are_refused() -> None:
    ticket = mint(SECRET, "s00-r001", 7, "watch", now_s=1000.0)
    body, _, signature = ticket.partition(".")
    with pytest.raises(InvalidTicket, match="signature"):
        verify("another-secret", ticket, now_s=1000.0)
    other = mint(SECRET, "s00-r002", 7, "drive", now_s=1000.0)
    with pytest.raises(InvalidTicket, match="signature"):
        verify(SECRET, f"{other.partition('.')[0]}.{signature}", now_s=1000.0)
    with pytest.raises(InvalidTicket, match="malformed"):
        verify(SECRET, body, now_s=1000.0)
    with pytest.raises(InvalidTicket):
        verify(SECRET, "!!!.???", now_s=1000.0)


def test_modes_are_checked_when_minting() -> None:
    with pytest.raises(ValueError, match="drive"):
        mint(SECRET, "s00-r001", 7, "admin")  # type: ignore[arg-type]
