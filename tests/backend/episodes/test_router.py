"""Episode endpoints: who sees what, and soft-deleted episodes are gone from every view."""

from __future__ import annotations

import httpx
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.episodes.models import Episode
from backend.fleet.service import ensure_robot, get_task_by_name
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer


def _recorded_episode(db: Session, settings: Settings, episode_id: str, tutor_id: int) -> None:
    relpath = f"episodes/2026/01/01/{episode_id}.mcap"
    (settings.storage_dir / relpath).parent.mkdir(parents=True, exist_ok=True)
    (settings.storage_dir / relpath).write_bytes(b"\x89MCAP0\r\n")
    ensure_robot(db, "s00-r000", 0)
    db.add(
        Episode(
            id=episode_id,
            robot_id="s00-r000",
            task_id=get_task_by_name(db, "pick_place").id,
            tutor_id=tutor_id,
            status="finished",
            outcome="success",
            file_path=relpath,
            summary={},
        )
    )
    db.commit()


def test_a_soft_deleted_episode_is_hidden_from_everyone_and_admins_can_list_it(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    tutor = make_user(db, "tutor")
    owner, admin = bearer(token_for(db, tutor)), bearer(token_for(db, make_user(db, "admin")))
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    _recorded_episode(db, settings, "gone", tutor.id)
    assert http.get("/api/episodes/gone", headers=owner).status_code == 200
    assert http.get("/api/episodes/gone/file", headers=owner).status_code == 200

    deleted = http.delete("/api/episodes/gone", headers=admin)
    assert deleted.status_code == 200 and deleted.json()["deleted"] is True
    for who in (owner, labeler, admin):
        for path in ("/api/episodes/gone", "/api/episodes/gone/file"):
            res = http.get(path, headers=who)
            assert res.status_code == 404, (path, res.text)
            assert res.json()["error"]["message"] == "no episode with id 'gone'"
        assert http.get("/api/episodes", headers=who).json()["total"] == 0
    trim = http.post("/api/episodes/gone/trim", headers=admin, json={"start_s": 0, "end_s": 1})
    assert trim.status_code == 404
    assert http.delete("/api/episodes/gone", headers=admin).json()["deleted"] is True

    listed = http.get("/api/episodes", params={"deleted": "true"}, headers=admin).json()
    assert [(e["id"], e["deleted"]) for e in listed["items"]] == [("gone", True)]
    refused = http.get("/api/episodes", params={"deleted": "true"}, headers=owner)
    assert refused.status_code == 403
    assert refused.json()["error"]["message"] == "only admins can list deleted episodes"


def test_the_tutors_name_is_listed_for_supervisors_admins_and_the_tutor_not_for_labelers(
    api: ApiServer, http: httpx.Client, db: Session
) -> None:
    ada = make_user(db, "tutor", username="ada")
    make_episode(db, tutor_id=ada.id)
    make_episode(db, tutor_id=None, mode="policy")
    # Who lists the episodes → the tutor names they see (None: blind), by hand.
    expected: dict[tuple[str, ...], list[str | None]] = {
        ("supervisor",): ["ada", None],
        ("admin",): ["ada", None],
        ("labeler",): [None, None],
        ("labeler", "supervisor"): ["ada", None],
    }
    for roles, names in expected.items():
        token = bearer(token_for(db, make_user(db, *roles)))
        items = http.get("/api/episodes", headers=token).json()["items"]
        by_mode = sorted(items, key=lambda e: e["mode"] != "teleop")
        assert [e["tutor_name"] for e in by_mode] == names, roles
    own = http.get("/api/episodes", headers=bearer(token_for(db, ada))).json()["items"]
    assert [e["tutor_name"] for e in own] == ["ada"]
