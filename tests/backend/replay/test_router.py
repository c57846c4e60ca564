"""Replay endpoints over HTTP: what a payload carries, when it is rebuilt, who may open it."""

from __future__ import annotations

import httpx
import numpy as np
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.episodes.models import Episode
from backend.replay.cameras import read_camera_frames
from backend.replay.service import REPLAY_SUBDIR
from backend.replay.wire import decode_payload
from sim_fleet.episode_reader import read_episode
from sim_fleet.robot import model as sonny
from tests.backend.replay.episodes import INTERVENTION_S, recorded_episode
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


def _payload(res: httpx.Response) -> tuple[dict, dict[str, np.ndarray]]:
    assert res.status_code == 200, res.text
    return decode_payload(res.content)


def test_the_payload_carries_the_recorded_arrays_and_events(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    tutor = make_user(db, "tutor")
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    episode = recorded_episode(db, settings.storage_dir, tutor.id)
    res = http.get(f"/api/episodes/{episode.file.episode_id}/replay", headers=labeler)
    assert res.headers["content-encoding"] == "gzip"
    assert res.headers["content-type"] == "application/octet-stream"
    assert res.headers["cache-control"] == "private, no-cache"
    header, arrays = _payload(res)

    recorded = read_episode(episode.file.path)
    for name in ("t_s", "qpos", "object_pos", "object_quat", "target_pos", "target_quat"):
        expected = getattr(recorded, name).astype(np.float32)
        assert arrays[name].shape == expected.shape, name
        np.testing.assert_array_equal(arrays[name], expected, err_msg=name)
    np.testing.assert_array_equal(arrays["gripper"], recorded.gripper.astype(np.float32))
    np.testing.assert_array_equal(arrays["target_clamped"] > 0.5, recorded.target_clamped)
    assert header["task"] == "pick_place"
    assert header["tutor_id"] == tutor.id and header["outcome"] == episode.outcome
    assert header["fps"] == 50.0 and header["frame_count"] == recorded.frame_count == 200
    assert header["joint_names"] == list(recorded.joint_names)
    sim = [(m["name"], m["index"]) for m in header["markers"]["sim"]]
    assert sim == [(name, k) for k, (name, _) in enumerate(episode.detected)]
    assert [m["t_s"] for m in header["markers"]["sim"]] == [t for _, t in episode.detected]
    pressed = [(m["name"], m["index"], m["t_s"]) for m in header["markers"]["tutor"]]
    assert pressed == [(n, k, t) for k, (n, t) in enumerate(episode.tutor_markers)]
    assert len(pressed) == len(episode.detected) == 3
    spans = [e["t_s"] for e in header["events"] if e["kind"] == "intervention"]
    assert np.allclose(spans, INTERVENTION_S, atol=0.021)
    assert [e["data"]["outcome"] for e in header["events"] if e["kind"] == "outcome"] == [
        episode.outcome
    ]
    (camera,) = header["cameras"]
    assert camera["name"] == "head_cam" and camera["format"] == "jpeg"
    assert len(camera["t_s"]) == 40  # 10 Hz for 4 s

    # The same bytes again: the client's copy is current.
    again = http.get(
        f"/api/episodes/{episode.file.episode_id}/replay",
        headers={**labeler, "If-None-Match": res.headers["etag"]},
    )
    assert again.status_code == 304 and again.content == b""
    # A client that does not take gzip gets the payload as it is.
    plain = httpx.get(
        f"{api.url}/api/episodes/{episode.file.episode_id}/replay",
        headers={**labeler, "Accept-Encoding": "identity"},
    )
    assert "content-encoding" not in plain.headers
    assert decode_payload(plain.content)[0] == header


def test_blind_replays_leave_out_the_tutor_and_the_outcome(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    tutor = make_user(db, "tutor")
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    episode = recorded_episode(db, settings.storage_dir, tutor.id, camera_hz=0)
    url = f"/api/episodes/{episode.file.episode_id}/replay"
    seen, seen_arrays = _payload(http.get(url, headers=labeler))
    blind_res = http.get(url, params={"blind": "true"}, headers=labeler)
    blind, blind_arrays = _payload(blind_res)
    assert blind["blind"] is True and seen["blind"] is False
    assert blind["tutor_id"] is None and blind["outcome"] is None
    assert [e for e in blind["events"] if e["kind"] == "outcome"] == []
    assert seen["tutor_id"] == tutor.id and seen["outcome"] == episode.outcome
    assert blind["markers"] == seen["markers"] and blind["cameras"] == []
    for name, values in seen_arrays.items():
        np.testing.assert_array_equal(blind_arrays[name], values)
    assert blind_res.headers["etag"] != http.get(url, headers=labeler).headers["etag"]


def test_a_changed_file_is_replayed_from_its_new_content(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    first = recorded_episode(db, settings.storage_dir, None, duration_s=2.0, camera_hz=0)
    episode_id = first.file.episode_id
    url = f"/api/episodes/{episode_id}/replay"
    before = http.get(url, headers=labeler)
    assert _payload(before)[0]["frame_count"] == 100
    cache = settings.artifacts_dir / REPLAY_SUBDIR
    built = sorted(p.name for p in cache.iterdir())
    assert built == [f"{episode_id}-{first.file.sha256[:12]}{s}" for s in (".bin", ".blind.bin")]

    # The file is replaced (say, restored from a backup of a longer recording).
    first.file.path.unlink()
    second = recorded_episode(
        db, settings.storage_dir, None, duration_s=3.0, camera_hz=0, episode_id=episode_id
    )
    assert second.file.path == first.file.path
    after = http.get(url, headers={**labeler, "If-None-Match": before.headers["etag"]})
    header, arrays = _payload(after)
    assert header["frame_count"] == 150 and arrays["qpos"].shape[0] == 150
    assert after.headers["etag"] != before.headers["etag"]
    assert sorted(p.name for p in cache.iterdir()) == [
        f"{episode_id}-{second.file.sha256[:12]}{s}" for s in (".bin", ".blind.bin")
    ]


def test_tutors_replay_their_own_episodes_and_staff_every_one(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    owner_user = make_user(db, "tutor")
    owner = bearer(token_for(db, owner_user))
    other_tutor = bearer(token_for(db, make_user(db, "tutor")))
    staff = [bearer(token_for(db, make_user(db, role))) for role in ("labeler", "supervisor")]
    admin = bearer(token_for(db, make_user(db, "admin")))
    episode = recorded_episode(db, settings.storage_dir, owner_user.id, camera_hz=2.0)
    episode_id = episode.file.episode_id
    paths = [
        f"/api/episodes/{episode_id}/replay",
        f"/api/episodes/{episode_id}/replay/camera/head_cam",
    ]
    for who in (owner, *staff, admin):
        for path in paths:
            assert http.get(path, headers=who).status_code == 200, path
    for path in paths:
        refused = http.get(path, headers=other_tutor)
        missing = http.get(path.replace(episode_id, "no-such-episode"), headers=other_tutor)
        assert refused.status_code == missing.status_code == 404
        assert refused.json()["error"]["message"] == f"no episode with id {episode_id!r}"
        assert http.get(path).status_code == 401

    assert http.delete(f"/api/episodes/{episode_id}", headers=admin).status_code == 200
    for who in (owner, *staff, admin):
        for path in paths:
            assert http.get(path, headers=who).status_code == 404, path


def test_a_recording_episode_answers_409_and_one_without_a_file_404(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    episode = recorded_episode(db, settings.storage_dir, None, duration_s=1.0, camera_hz=0)
    row = db.get(Episode, episode.file.episode_id)
    assert row is not None
    row.status = "recording"
    db.commit()
    res = http.get(f"/api/episodes/{row.id}/replay", headers=labeler)
    assert res.status_code == 409
    assert res.json()["error"]["message"] == (
        f"episode {row.id} is still recording; its replay opens once it has ended"
    )
    row.status, row.file_path = "discarded", None
    db.commit()
    res = http.get(f"/api/episodes/{row.id}/replay", headers=labeler)
    assert res.status_code == 404 and "has no file" in res.json()["error"]["message"]


def test_a_damaged_or_empty_file_answers_409_and_nothing_is_kept(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    episode = recorded_episode(db, settings.storage_dir, None, duration_s=1.0, camera_hz=0)
    url = f"/api/episodes/{episode.file.episode_id}/replay"
    episode.file.path.write_bytes(b"not an episode file")
    res = http.get(url, headers=labeler)
    assert res.status_code == 409, res.text
    assert res.json()["error"]["message"] == (
        f"the file of episode {episode.file.episode_id} cannot be read: "
        "not an MCAP file: the MCAP magic is missing"
    )
    # A file cut right after its magic (a partial recovered with nothing in it).
    episode.file.path.write_bytes(b"\x89MCAP0\r\n")
    res = http.get(url, headers=labeler)
    assert res.status_code == 409
    assert res.json()["error"]["message"].endswith("holds no frames to replay")
    cache = settings.artifacts_dir / REPLAY_SUBDIR
    assert not cache.exists() or not any(cache.iterdir())


def test_camera_frames_are_the_recorded_images_nearest_in_time(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    episode = recorded_episode(db, settings.storage_dir, None, duration_s=2.0, camera_hz=5.0)
    episode_id = episode.file.episode_id
    (camera,) = read_camera_frames(episode.file.path.read_bytes())
    t_s = read_episode(episode.file.path).t_s
    url = f"/api/episodes/{episode_id}/replay/camera/head_cam"
    for k in (0, 37, 99):
        res = http.get(url, params={"frame": k}, headers=labeler)
        assert res.status_code == 200 and res.headers["content-type"] == "image/jpeg"
        nearest = int(np.argmin(np.abs(np.asarray(camera.t_s) - t_s[k])))
        assert res.content == camera.images[nearest], k
        cached = http.get(
            url, params={"frame": k}, headers={**labeler, "If-None-Match": res.headers["etag"]}
        )
        assert cached.status_code == 304
    unknown = http.get(f"/api/episodes/{episode_id}/replay/camera/left_wrist_cam", headers=labeler)
    assert unknown.status_code == 404
    assert unknown.json()["error"]["detail"] == {"expected": ["head_cam"]}
    beyond = http.get(url, params={"frame": 100}, headers=labeler)
    assert beyond.status_code == 422
    assert beyond.json()["error"]["detail"] == {"expected": "0 <= frame < 100"}


def test_the_model_is_cacheable_and_names_every_recorded_joint(
    http: httpx.Client, db: Session
) -> None:
    tutor = bearer(token_for(db, make_user(db, "tutor")))
    assert http.get("/api/replay/model").status_code == 401
    res = http.get("/api/replay/model", headers=tutor)
    assert res.status_code == 200
    assert res.headers["cache-control"] == "public, max-age=3600"
    model = res.json()
    columns = sorted(j["qpos_index"] for b in model["bodies"] for j in b["joints"])
    assert columns == list(range(len(model["joint_names"])))
    assert [model["bodies"][b]["object"] for b in model["objects"]] == list(
        range(len(model["object_names"]))
    )
    # Every geom but the floor plane (the page draws a grid).
    assert len(model["geoms"]) == sonny.build_model().ngeom - 1
    assert {g["type"] for g in model["geoms"]} <= {"box", "cylinder", "sphere", "capsule"}
    assert model["cameras"][0]["label"] == "Operator"
    cached = http.get("/api/replay/model", headers={**tutor, "If-None-Match": res.headers["etag"]})
    assert cached.status_code == 304 and cached.content == b""
