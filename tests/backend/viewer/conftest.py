"""Fixtures of the viewer tests: a real viewer process next to the API and the fleet."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import redis

from backend.config import Settings
from tests.viewer.process import viewer_process


@pytest.fixture()
def viewer(settings: Settings, redis_client: redis.Redis) -> Iterator[str]:
    with viewer_process(settings, redis_client) as url:
        yield url
