"""Liveness of every component: database, Redis, fleet shards, workers."""
