"""Where episode files live, and how their creation is made durable."""

from __future__ import annotations

import datetime as dt
import os
import re
from pathlib import Path

PARTIAL_SUFFIX = ".partial"
_EPISODE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def episode_relpath(episode_id: str, started_at: dt.datetime) -> str:
    """``yyyy/mm/dd/{episode_id}.mcap`` for the UTC date of ``started_at``.

    Raises:
        ValueError: if the id is not 1-128 characters of ``A-Z a-z 0-9 . _ -``.
    """
    if not _EPISODE_ID.match(episode_id):
        raise ValueError(
            f"episode id {episode_id!r} is not a safe file name; "
            "use 1-128 characters from A-Z a-z 0-9 . _ - (a UUID works)"
        )
    day = as_utc(started_at)
    return f"{day:%Y/%m/%d}/{episode_id}.mcap"


def fsync_directory(directory: Path) -> None:
    """Makes a rename or unlink in ``directory`` durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def as_utc(moment: dt.datetime) -> dt.datetime:
    """``moment`` in UTC; a naive datetime is taken as UTC, which is what the database stores."""
    if moment.tzinfo is None:
        return moment.replace(tzinfo=dt.UTC)
    return moment.astimezone(dt.UTC)


def unix_ns(moment: dt.datetime) -> int:
    """``moment`` in [ns] since the Unix epoch, exactly (no float rounding)."""
    delta = as_utc(moment) - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000
