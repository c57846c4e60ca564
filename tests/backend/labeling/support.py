"""Helpers of the labeling tests: label bodies, row counts."""

from __future__ import annotations

from typing import Any

import httpx
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.labeling.models import (
    ComparisonLabel,
    GoldLabel,
    MarkerLabel,
    McqLabel,
    QualityLabel,
    Rubric,
    ThumbsLabel,
)

TABLES = (McqLabel, QualityLabel, ThumbsLabel, MarkerLabel, ComparisonLabel, GoldLabel, Rubric)


def row_counts(db: Session) -> dict[str, int]:
    """Rows per labeling table, read in a fresh transaction (the API wrote them)."""
    db.rollback()
    return {
        model.__tablename__: db.scalar(select(func.count()).select_from(model)) or 0
        for model in TABLES
    }


def rubric(http: httpx.Client, headers: dict[str, str], task: str = "pick_place") -> dict[str, Any]:
    res = http.get(f"/api/tasks/{task}/rubric", headers=headers)
    assert res.status_code == 200, res.text
    return dict(res.json())


def all_yes(rubric: dict[str, Any]) -> dict[str, bool]:
    return {q["key"]: True for q in rubric["questions"]}


def fields(res: httpx.Response) -> list[str]:
    """The fields a 422 names."""
    assert res.status_code == 422, res.text
    body = res.json()["error"]
    assert body["code"] == "invalid_input"
    return [entry["field"] for entry in body["detail"]]
