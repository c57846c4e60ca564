"""Evaluating policies in simulation: rollouts on held-out seeds, statistics, baselines."""
