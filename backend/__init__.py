"""dfactory API server: the REST/WebSocket backend of a robot data factory."""

__version__ = "0.1.0"
