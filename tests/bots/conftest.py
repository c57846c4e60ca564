"""Fixtures shared with the policy runner's tests (bot supervisors need a runner)."""

from tests.sim_fleet.pilot.test_pilot import start_pilot  # noqa: F401
