"""The ``evaluate`` job over the real path: submitted through the jobs API, run in process,
its evaluation read back through the policy API and compared side by side."""

from __future__ import annotations

import json
import time
import uuid
from concurrent.futures import ThreadPoolExecutor

import httpx
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.fleet.service import get_task_by_name
from backend.jobs import service as jobs_service
from backend.jobs.models import Job, JobKind, JobStatus
from backend.policies.models import Policy, PolicyEvaluation
from sim_fleet.seeds import EVALUATION_SEED_START
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.workers.support import job_row
from workers.evaluate.job import run_evaluate_job
from workers.runtime import run_job


def _baseline_policy(db: Session, settings: Settings, baseline: str) -> str:
    """A registered policy whose checkpoint folder names a reference baseline."""
    policy_id = str(uuid.uuid4())
    relative = f"artifacts/policies/{policy_id}"
    folder = settings.storage_dir / relative
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"baseline": baseline}))
    db.add(
        Policy(
            id=policy_id,
            name=f"{baseline} baseline",
            task_id=get_task_by_name(db, "pick_place").id,
            head="chunk",
            objective="bc",
            checkpoint_path=relative,
        )
    )
    db.commit()
    return policy_id


def _submit(http: httpx.Client, headers: dict[str, str], params: dict[str, object]) -> str:
    res = http.post("/api/jobs", json={"kind": "evaluate", "params": params}, headers=headers)
    assert res.status_code == 201, res.text
    return str(res.json()["id"])


def test_evaluations_are_recorded_and_compared(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    expert = _baseline_policy(db, settings, "expert")
    random = _baseline_policy(db, settings, "random")
    for policy_id in (expert, random):
        job_id = _submit(http, admin, {"policy_id": policy_id, "episodes": 4, "robots": 4})
        assert run_job(job_id, run_evaluate_job, settings) == "succeeded"
    job = http.get(f"/api/jobs/{job_id}", headers=admin).json()
    assert job["status"] == "succeeded" and job["progress"] == 1.0
    assert job["result"]["policy_id"] == random and job["result"]["episodes"] == 4

    detail = http.get(f"/api/policies/{expert}", headers=admin).json()
    [evaluation] = detail["evaluations"]
    assert evaluation["task"] == "pick_place" and evaluation["successes"] >= 3
    assert [row["seed"] for row in evaluation["per_seed"]] == [
        EVALUATION_SEED_START + k for k in range(4)
    ]
    assert detail["metrics"]["evaluation"]["success_rate"] == evaluation["success_rate"]

    res = http.get("/api/policies/compare", params={"ids": f"{expert},{random}"}, headers=admin)
    assert res.status_code == 200, res.text
    body = res.json()
    assert [item["id"] for item in body["items"]] == [expert, random]
    top, bottom = (item["evaluation"] for item in body["items"])
    assert top["success_rate"] > bottom["success_rate"]
    assert top["ci_low"] > bottom["ci_low"]
    assert body["subtasks"] == ["grasp_object", "lift_object", "place_in_tote"]
    assert body["same_seeds"] is True
    assert top["seed_first"] == EVALUATION_SEED_START

    missing = http.get("/api/policies/compare", params={"ids": f"{expert},nope"}, headers=admin)
    assert missing.status_code == 404 and "nope" in missing.text
    empty = http.get("/api/policies/compare", params={"ids": " , "}, headers=admin)
    assert empty.status_code == 422


def test_bad_params_are_refused_naming_the_field(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings
) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    policy_id = _baseline_policy(db, settings, "expert")
    cases = [
        ({"policy_id": policy_id, "seed_start": 5}, "params.seed_start", 422),
        ({"policy_id": policy_id, "episodes": 0}, "params.episodes", 422),
        ({"policy_id": policy_id, "task": "synthetic"}, "params.task", 422),
        ({"policy_id": "no-such-policy"}, "no-such-policy", 404),
    ]
    for params, named, status in cases:
        res = http.post("/api/jobs", json={"kind": "evaluate", "params": params}, headers=admin)
        assert res.status_code == status, res.text
        assert named in res.text
    assert db.scalar(select(func.count()).select_from(PolicyEvaluation)) == 0


def test_cancel_stops_the_evaluation_midway_without_recording_it(
    db: Session, settings: Settings
) -> None:
    admin = make_user(db, "admin")
    policy_id = _baseline_policy(db, settings, "random")
    params = jobs_service.prepare_params(
        db, JobKind.evaluate, {"policy_id": policy_id, "episodes": 3, "robots": 1}
    )
    job_id = str(uuid.uuid4())
    db.add(Job(id=job_id, kind="evaluate", status=JobStatus.queued, params=params))
    db.commit()
    with ThreadPoolExecutor(1) as pool:
        attempt = pool.submit(run_job, job_id, run_evaluate_job, settings)
        deadline = time.monotonic() + 60
        while not job_row(db, job_id).message.startswith("1/3 episodes"):
            assert time.monotonic() < deadline and not attempt.done(), attempt
            time.sleep(0.02)
        jobs_service.cancel_job(db, job_id, admin)
        db.commit()
        assert attempt.result(timeout=60) == "cancelled"
    assert job_row(db, job_id).status == "cancelled"
    assert db.scalar(select(func.count()).select_from(PolicyEvaluation)) == 0
