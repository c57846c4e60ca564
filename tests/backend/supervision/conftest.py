"""Fixtures shared with the policy runner's tests."""

from tests.sim_fleet.pilot.test_pilot import start_pilot  # noqa: F401
