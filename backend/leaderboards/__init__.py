"""Leaderboards: tutors and labelers per task, their drift over time."""
