"""Policies on the fleet: the shared deployment table and the policy runner (``dfactory pilot``)."""
