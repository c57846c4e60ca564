"""Policies learned from the factory's datasets (torch): configs, features, heads, training,
checkpoints and the runtime that executes them on robots.

`configuration` imports no torch, so the API can validate a train job's parameters; the
other modules import it.
"""
