"""Labeling: rubrics, the five label kinds, the labeling queue and quality control."""
