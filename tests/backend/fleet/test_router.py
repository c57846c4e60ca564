"""The live fleet over HTTP: who may see it, and what each role sees of the shards."""

from __future__ import annotations

import subprocess
import time

import httpx
from sqlalchemy.orm import Session

from tests.factories import bearer, make_user, token_for


def test_the_live_fleet_is_for_supervisors_and_only_admins_see_process_ids(
    http: httpx.Client, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    supervisor = bearer(token_for(db, make_user(db, "supervisor")))
    admin = bearer(token_for(db, make_user(db, "admin")))
    for path in ("/api/robots", "/api/robots/s00-r000", "/api/shards", "/api/queue"):
        refused = http.get(path, headers=labeler)
        assert refused.status_code == 403, path
        assert "supervisor" in refused.json()["error"]["message"], path
        assert http.get(path, headers=supervisor).status_code == 200, path

    deadline = time.monotonic() + 10.0
    while not http.get("/api/shards", headers=admin).json():
        assert time.monotonic() < deadline, "the shard never reported itself"
        time.sleep(0.1)
    as_admin = http.get("/api/robots", headers=admin).json()["items"]
    assert {r["detail"]["pid"] for r in as_admin} == {fleet.pid}
    assert [s["pid"] for s in http.get("/api/shards", headers=admin).json()] == [fleet.pid]

    robots = http.get("/api/robots", headers=supervisor).json()["items"]
    assert [r["id"] for r in robots] == ["s00-r000", "s00-r001"]
    assert all("pid" not in r["detail"] for r in robots)
    assert "pid" not in http.get("/api/robots/s00-r000", headers=supervisor).json()["detail"]
    assert [s["pid"] for s in http.get("/api/shards", headers=supervisor).json()] == [None]
