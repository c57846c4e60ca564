"""Prometheus metrics: the API's request latency and the factory's state at ``GET /metrics``."""
