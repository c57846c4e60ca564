"""Robots, the task catalog and the live fleet registry."""
