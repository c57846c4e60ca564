"""The labeling tests' people (one account and API token per role) for the reward tests."""

from tests.backend.labeling.conftest import crew

__all__ = ["crew"]
