"""Recorded episodes: registry, search and download."""
