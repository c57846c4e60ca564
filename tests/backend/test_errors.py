"""Bad input gets a JSON error naming the field and the expected form, and changes nothing."""

from __future__ import annotations

import httpx
from sqlalchemy.orm import Session

from tests.factories import bearer, make_user, token_for


def test_unknown_json_fields_are_refused(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "tutor"))
    res = http.post("/api/auth/tokens", json={"name": "x", "colour": "red"}, headers=bearer(token))
    assert res.status_code == 422
    body = res.json()["error"]
    assert body["code"] == "invalid_input"
    assert body["detail"][0]["field"] == "body.colour"
    assert len(http.get("/api/auth/tokens", headers=bearer(token)).json()) == 1


def test_wrong_type_names_field_and_expected_form(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.get("/api/users?limit=many", headers=bearer(token))
    assert res.status_code == 422
    detail = res.json()["error"]["detail"][0]
    assert detail["field"] == "query.limit"
    assert "integer" in detail["message"]


def test_openapi_docs_are_served(http: httpx.Client) -> None:
    assert http.get("/docs").status_code == 200
    spec = http.get("/openapi.json").json()
    assert "/api/health" in spec["paths"]
