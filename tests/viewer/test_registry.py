"""Picking a viewer process for a robot."""

from __future__ import annotations

from viewer.registry import ViewerEntry, decode_registry, encode_entry, pick_viewer


def _entry(url: str, shards: tuple[int, ...] | None, views: int, age_s: float) -> ViewerEntry:
    return ViewerEntry(url=url, shards=shards, views=views, heartbeat_at=1000.0 - age_s)


def test_the_live_viewer_of_the_shard_with_fewest_views_wins() -> None:
    entries = [
        _entry("ws://a:1", (0,), 5, 0.5),
        _entry("ws://b:1", (0, 1), 2, 0.5),
        _entry("ws://c:1", None, 0, 30.0),  # stale heartbeat: crashed
        _entry("ws://d:1", (1,), 0, 0.5),
    ]
    assert pick_viewer(entries, 0, now_s=1000.0).url == "ws://b:1"  # type: ignore[union-attr]
    assert pick_viewer(entries, 1, now_s=1000.0).url == "ws://d:1"  # type: ignore[union-attr]
    assert pick_viewer(entries, 7, now_s=1000.0) is None


def test_entries_round_trip_through_the_registry_encoding() -> None:
    raw = {b"ws://a:1": encode_entry((0, 2), 3), b"ws://b:1": encode_entry(None, 0)}
    a, b = decode_registry(raw)
    assert (a.url, a.shards, a.views) == ("ws://a:1", (0, 2), 3)
    assert b.shards is None and b.serves(42)
