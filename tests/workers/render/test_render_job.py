"""The render job through the API: a recorded episode's cameras rendered to MP4, linked from
the episode and streamed to staff and its tutor; bad input is refused and makes no job."""

from __future__ import annotations

import io

import av
import httpx
import redis
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.jobs.models import Job
from bots.demonstrations import announce, record_demonstrations, wait_until_registered
from tests.factories import bearer, make_episode, make_user, token_for
from tests.services import ApiServer
from tests.workers.rewards_support import submit_job
from workers.render.job import run_render_job
from workers.runtime import run_job

FPS = 5


def _decode(content: bytes) -> tuple[int, float, tuple[int, int]]:
    with av.open(io.BytesIO(content)) as container:
        stream = container.streams.video[0]
        frames = list(container.decode(stream))
        assert stream.average_rate is not None
        return len(frames), float(stream.average_rate), (frames[0].width, frames[0].height)


def test_render_job_videos_decode_are_linked_and_streamed_to_staff_and_the_tutor(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, redis_client: redis.Redis
) -> None:
    tutor_user = make_user(db, "tutor")
    tutor = bearer(token_for(db, tutor_user))
    stranger = bearer(token_for(db, make_user(db, "tutor")))
    admin = bearer(token_for(db, make_user(db, "admin")))
    (demo,) = record_demonstrations(settings.storage_dir, 1, ["pick_place"], [tutor_user.id])
    announce(redis_client, [demo])
    wait_until_registered(api.url, admin, [demo.episode_id])
    episode_url = f"/api/episodes/{demo.episode_id}"
    assert http.get(episode_url, headers=admin).json()["videos"] == {}
    assert http.get(f"{episode_url}/videos/head_cam", headers=admin).status_code == 404

    params = {"episode_id": demo.episode_id, "cameras": ["head_cam", "right_wrist_cam"]}
    job = submit_job(http, admin, "render", {**params, "fps": FPS, "width": 96, "height": 64})
    assert run_job(str(job["id"]), run_render_job, settings) == "succeeded"
    done = http.get(f"/api/jobs/{job['id']}", headers=admin).json()
    assert done["status"] == "succeeded" and done["progress"] == 1.0
    expected_frames = int(float(demo.finished["duration_s"]) * FPS + 1e-5) + 1
    assert done["result"]["frame_count"] == expected_frames

    videos = http.get(episode_url, headers=tutor).json()["videos"]
    assert videos == {
        "head_cam": f"{episode_url}/videos/head_cam",
        "right_wrist_cam": f"{episode_url}/videos/right_wrist_cam",
    }
    for who in (admin, tutor):
        response = http.get(videos["head_cam"], headers=who)
        assert response.status_code == 200
        assert response.headers["content-type"] == "video/mp4"
        assert _decode(response.content) == (expected_frames, FPS, (96, 64))
    # A browser seeks with byte ranges.
    part = http.get(videos["right_wrist_cam"], headers={**tutor, "Range": "bytes=0-99"})
    assert part.status_code == 206 and len(part.content) == 100
    assert http.get(videos["head_cam"], headers=stranger).status_code == 404
    assert http.get(f"{episode_url}/videos/left_wrist_cam", headers=admin).status_code == 404

    # Rendering one camera again replaces it and leaves the other in place.
    again = submit_job(
        http,
        admin,
        "render",
        {
            "episode_id": demo.episode_id,
            "cameras": ["head_cam"],
            "fps": 2,
            "width": 32,
            "height": 32,
        },
    )
    assert run_job(str(again["id"]), run_render_job, settings) == "succeeded"
    head = http.get(videos["head_cam"], headers=admin)
    assert _decode(head.content)[1:] == (2, (32, 32))
    assert set(http.get(episode_url, headers=admin).json()["videos"]) == set(videos)


def test_render_job_refuses_an_unknown_camera_and_an_episode_without_a_file(
    api: ApiServer, http: httpx.Client, db: Session
) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    no_file = make_episode(db, status="recording", outcome=None)
    before = db.scalar(select(func.count()).select_from(Job))

    def submit(params: dict[str, object]) -> httpx.Response:
        return http.post("/api/jobs", headers=admin, json={"kind": "render", "params": params})

    unknown = submit({"episode_id": no_file.id, "cameras": ["tail_cam"]})
    assert unknown.status_code == 422
    assert unknown.json()["error"]["detail"][0]["field"] == "params.cameras.0"
    odd = submit({"episode_id": no_file.id, "width": 321})
    assert odd.status_code == 422
    missing = submit({"episode_id": no_file.id})
    assert missing.status_code == 422
    assert "has no file" in missing.json()["error"]["message"]
    assert submit({"episode_id": "nope"}).status_code == 404
    video = http.get(f"/api/episodes/{no_file.id}/videos/tail_cam", headers=admin)
    assert video.status_code == 422
    db.expire_all()
    assert db.scalar(select(func.count()).select_from(Job)) == before
