"""Rewards from labels: ratings, active pairing, fusion into R and per-frame shaping."""
