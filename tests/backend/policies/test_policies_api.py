"""The policy registry over HTTP: lists, detail with evaluations, download, retire, upload,
and the train job's parameters checked at submission."""

from __future__ import annotations

import io
import subprocess
import sys
import tarfile
import uuid

import httpx
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.db import utcnow
from backend.jobs.models import Job, JobKind, JobStatus
from backend.policies import repository
from backend.policies.models import Policy, PolicyEvaluation, PolicyStatus
from tests.backend.policies.support import (
    HISTORY,
    TASK,
    checkpoint_files,
    evaluation_result,
    make_dataset,
    make_policy,
)
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


@pytest.fixture()
def people(db: Session) -> dict[str, dict[str, str]]:
    return {role: bearer(token_for(db, make_user(db, role))) for role in ("admin", "supervisor")}


def tar_of(files: dict[str, bytes], folder: str | None = "policy") -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(f"{folder}/{name}" if folder else name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buffer.getvalue()


def untar(data: bytes) -> dict[str, bytes]:
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:") as tar:
        return {
            m.name: tar.extractfile(m).read()  # type: ignore[union-attr]
            for m in tar.getmembers()
        }


def test_list_filters_and_shows_the_newest_evaluation(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, people: dict
) -> None:
    chunk = make_policy(db, settings)
    flow = make_policy(db, settings, head="flow", objective="awbc")
    other = make_policy(db, settings, task="handover", status=PolicyStatus.retired)
    repository.record_evaluation(db, chunk.id, None, evaluation_result(3))
    repository.record_evaluation(db, chunk.id, None, evaluation_result(8))
    db.commit()
    sup = people["supervisor"]

    body = http.get("/api/policies", headers=sup).json()
    assert body["total"] == 3
    assert [p["id"] for p in body["items"]] == [other.id, flow.id, chunk.id]
    by_id = {p["id"]: p for p in body["items"]}
    assert by_id[chunk.id]["latest_evaluation"]["successes"] == 8
    assert by_id[flow.id]["latest_evaluation"] is None
    assert (by_id[flow.id]["head"], by_id[flow.id]["objective"]) == ("flow", "awbc")
    assert by_id[chunk.id]["metrics"]["history"] == HISTORY
    assert by_id[chunk.id]["task"] == TASK

    only = http.get("/api/policies", params={"task": TASK, "status": "active"}, headers=sup)
    assert {p["id"] for p in only.json()["items"]} == {chunk.id, flow.id}
    retired = http.get("/api/policies", params={"status": "retired"}, headers=sup).json()
    assert [p["id"] for p in retired["items"]] == [other.id]
    page = http.get("/api/policies", params={"limit": 1, "offset": 1}, headers=sup).json()
    assert (page["total"], [p["id"] for p in page["items"]]) == (3, [flow.id])
    unknown = http.get("/api/policies", params={"task": "juggling"}, headers=sup)
    assert unknown.status_code == 404 and "pick_place" in unknown.text


def test_detail_lists_evaluations_and_a_rerun_replaces_its_own(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, people: dict
) -> None:
    policy = make_policy(db, settings)
    job = Job(
        id=str(uuid.uuid4()),
        kind=JobKind.train,
        status=JobStatus.running,
        params={},
        created_at=utcnow(),
    )
    db.add(job)
    db.commit()
    repository.record_evaluation(db, policy.id, job.id, evaluation_result(2))
    db.commit()
    # The same job again (a rerun after a crash): one row, the new numbers.
    repository.record_evaluation(db, policy.id, job.id, evaluation_result(7))
    db.commit()
    assert db.scalar(select(func.count()).select_from(PolicyEvaluation)) == 1

    detail = http.get(f"/api/policies/{policy.id}", headers=people["supervisor"]).json()
    assert detail["config"]["policy"]["hidden_dim"] == 32
    [evaluation] = detail["evaluations"]
    assert (evaluation["successes"], evaluation["job_id"]) == (7, job.id)
    assert evaluation["subtask_rates"] == pytest.approx({"pick": 0.8, "place": 0.7})
    assert len(evaluation["per_seed"]) == 10
    listed = http.get(f"/api/policies/{policy.id}/evaluations", headers=people["supervisor"])
    assert listed.json()["total"] == 1
    missing = http.get(f"/api/policies/{uuid.uuid4()}", headers=people["supervisor"])
    assert missing.status_code == 404


def test_record_evaluation_refuses_an_incomplete_result(db: Session, settings: Settings) -> None:
    policy = make_policy(db, settings)
    result = evaluation_result(1)
    del result["ci_low"]
    with pytest.raises(ValueError, match="ci_low"):
        repository.record_evaluation(db, policy.id, None, result)


def test_download_streams_the_checkpoint_folder_as_a_tar(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, people: dict
) -> None:
    policy = make_policy(db, settings)
    res = http.get(f"/api/policies/{policy.id}/download", headers=people["supervisor"])
    assert res.status_code == 200
    assert res.headers["content-type"] == "application/x-tar"
    assert f"policy-{policy.id}.tar" in res.headers["content-disposition"]
    files = untar(res.content)
    expected = {f"policy-{policy.id}/{k}": v for k, v in checkpoint_files().items()}
    assert files == expected

    # The files gone from the storage: a 404 that says so, not a broken stream.
    for path in (settings.storage_dir / policy.checkpoint_path).iterdir():
        path.unlink()
    (settings.storage_dir / policy.checkpoint_path).rmdir()
    gone = http.get(f"/api/policies/{policy.id}/download", headers=people["supervisor"])
    assert gone.status_code == 404 and "missing" in gone.json()["error"]["message"]


def test_retire_is_for_admins_and_happens_once(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, people: dict
) -> None:
    policy = make_policy(db, settings)
    url = f"/api/policies/{policy.id}/retire"
    assert http.post(url, headers=people["supervisor"]).status_code == 403
    res = http.post(url, headers=people["admin"])
    assert res.status_code == 200, res.text
    assert res.json()["status"] == "retired" and res.json()["retired_at"]
    again = http.post(url, headers=people["admin"])
    assert again.status_code == 409
    # Still downloadable and listed as retired.
    assert http.get(f"/api/policies/{policy.id}/download", headers=people["admin"]).is_success


def test_upload_registers_a_checkpoint_trained_elsewhere(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, people: dict
) -> None:
    dataset = make_dataset(db)
    files = checkpoint_files("flow", "bc")
    files["model.safetensors"] = bytes(3 * 1024 * 1024)  # over the API's usual body limit
    res = http.post(
        "/api/policies",
        params={"name": "from the lab", "dataset_id": dataset.id},
        content=tar_of(files),
        headers={**people["admin"], "Content-Type": "application/x-tar"},
    )
    assert res.status_code == 201, res.text
    body = res.json()
    assert (body["name"], body["task"], body["head"], body["job_id"]) == (
        "from the lab",
        TASK,
        "flow",
        None,
    )
    assert body["dataset_id"] == dataset.id and body["metrics"]["history"] == HISTORY
    down = http.get(f"/api/policies/{body['id']}/download", headers=people["admin"])
    assert untar(down.content) == {f"policy-{body['id']}/{k}": v for k, v in files.items()}
    assert not [p for p in (settings.artifacts_dir / "policies").iterdir() if p.name[0] == "."]


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        (b"not a tar at all", "not a readable tar"),
        (tar_of({"config.json": checkpoint_files()["config.json"]}), "no model file"),
        (tar_of({"model.pt": b"x"}), "no config.json"),
        (
            tar_of({**checkpoint_files(), "config.json": b'{"policy": {}, "train": {"steps": 0}}'}),
            "steps",
        ),
        (tar_of({"a/b/config.json": b"{}"}, folder=None), "not a checkpoint file"),
    ],
)
def test_upload_refuses_what_is_not_a_checkpoint(
    api: ApiServer, http: httpx.Client, db: Session, people: dict, body: bytes, expected: str
) -> None:
    res = http.post(
        "/api/policies",
        content=body,
        headers={**people["admin"], "Content-Type": "application/x-tar"},
    )
    assert res.status_code == 422, res.text
    assert expected in res.text
    assert db.scalar(select(func.count()).select_from(Policy)) == 0


def test_upload_refuses_links(api: ApiServer, http: httpx.Client, people: dict) -> None:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        link = tarfile.TarInfo("config.json")
        link.type, link.linkname = tarfile.SYMTYPE, "/etc/passwd"
        tar.addfile(link)
    res = http.post("/api/policies", content=buffer.getvalue(), headers=people["admin"])
    assert res.status_code == 422 and "not a checkpoint file" in res.text


def test_upload_is_for_admins(api: ApiServer, http: httpx.Client, people: dict) -> None:
    body = tar_of(checkpoint_files())
    res = http.post("/api/policies", content=body, headers=people["supervisor"])
    assert res.status_code == 403


def test_train_job_params_are_checked_at_submission(
    api: ApiServer, http: httpx.Client, db: Session, people: dict
) -> None:
    dataset = make_dataset(db)
    admin = people["admin"]

    def submit(params: dict) -> httpx.Response:
        return http.post("/api/jobs", json={"kind": "train", "params": params}, headers=admin)

    bad = submit({"dataset_id": dataset.id, "steps": 0})
    assert bad.status_code == 422
    assert bad.json()["error"]["detail"][0]["field"] == "params.steps"
    unknown = submit({"dataset_id": dataset.id, "stepz": 10})
    assert unknown.status_code == 422 and "params.stepz" in unknown.text
    head = submit({"dataset_id": dataset.id, "head": "diffusion"})
    assert head.status_code == 422 and "'chunk'" in head.text
    assert submit({"dataset_id": str(uuid.uuid4())}).status_code == 404
    assert submit({"steps": 10}).status_code == 422

    ok = submit({"dataset_id": dataset.id, "head": "flow", "steps": 300, "batch_size": 32})
    assert ok.status_code == 201, ok.text
    stored = ok.json()["params"]
    assert stored["task"] == TASK and stored["dataset_path"] == dataset.path
    assert stored["policy"]["head"] == "flow" and stored["policy"]["horizon"] == 16
    assert stored["train"]["steps"] == 300 and stored["train"]["objective"] == "bc"
    assert stored["name"] == f"{TASK} flow bc 300 steps"


def test_the_api_process_validates_train_params_without_torch() -> None:
    code = (
        "import sys; from backend.app import create_app; create_app(); "
        "from backend.policies.training import build_configs; "
        "build_configs({'head': 'flow', 'steps': 5}); print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
