"""``dfactory train`` end to end: a dataset folder in, a policy folder out, registered with
a running API through ``POST /api/policies``, and resumed when run again."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import httpx
from sqlalchemy.orm import Session

from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from workers.datasets.synthetic import record_synthetic_episodes
from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
from workers.vn import VNParams

TINY = ["--set", "hidden_dim=32", "--set", "n_layers=2", "--set", "horizon=8"]
TINY += ["--set", "n_action_steps=4", "--set", "checkpoint_every=20"]


def dataset_folder(root: Path) -> Path:
    files = record_synthetic_episodes(root / "episodes", 4, seed=5)
    out = root / "dataset"
    out.mkdir()
    build_vn_dataset(
        [EpisodeSource(f.episode_id, f.path) for f in files],
        VNParams(rate_hz=10.0),
        out,
        name="lab dataset",
        task="pick_place",
        dataset_id="d-lab",
    )
    return out


def dfactory_train(*args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    return subprocess.run(
        [sys.executable, "-m", "cli", "train", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


def test_train_registers_the_policy_with_the_api_and_resumes(
    api: ApiServer, http: httpx.Client, db: Session, tmp_path: Path
) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    data = dataset_folder(tmp_path)
    out = tmp_path / "run"
    token = admin["Authorization"].removeprefix("Bearer ")
    common = ["--dataset", str(data), "--batch-size", "32", "--out", str(out), *TINY]

    first = dfactory_train(*common, "--steps", "40", "--json")
    assert first.returncode == 0, first.stderr
    assert "step 40/40" in first.stderr
    local = json.loads(first.stdout)
    assert local["steps"] == 40 and local["resumed_from_step"] is None
    assert (Path(local["policy_dir"]) / "config.json").is_file()

    # Other settings in the same folder are refused (its checkpoints are of another run);
    # the same command resumes (here from its last step) and registers the result.
    second = dfactory_train(
        *common,
        "--steps",
        "60",
        "--head",
        "chunk",
        "--name",
        "lab run",
        "--url",
        api.url,
        "--token",
        token,
        "--json",
    )
    assert second.returncode != 0 and "other configs" in second.stderr, second.stderr
    second = dfactory_train(
        *common,
        "--steps",
        "40",
        "--name",
        "lab run",
        "--url",
        api.url,
        "--token",
        token,
        "--json",
    )
    assert second.returncode == 0, second.stderr
    summary = json.loads(second.stdout)
    assert summary["resumed_from_step"] == 40
    policy = http.get(f"/api/policies/{summary['policy_id']}", headers=admin).json()
    assert (policy["name"], policy["task"], policy["head"], policy["job_id"]) == (
        "lab run",
        "pick_place",
        "chunk",
        None,
    )
    assert policy["config"]["policy"]["hidden_dim"] == 32
    assert policy["metrics"]["steps"] == 40
    down = http.get(f"/api/policies/{policy['id']}/download", headers=admin)
    with tarfile.open(fileobj=io.BytesIO(down.content)) as tar:
        names = {Path(m.name).name: tar.extractfile(m).read() for m in tar}  # type: ignore[union-attr]
    assert names["config.json"] == (Path(summary["policy_dir"]) / "config.json").read_bytes()


def test_train_refuses_a_bad_config_naming_the_field(tmp_path: Path) -> None:
    res = dfactory_train("--dataset", str(tmp_path), "--steps", "0")
    assert res.returncode == 2 and "steps" in res.stderr
    res = dfactory_train("--dataset", str(tmp_path), "--set", "horizon=4", "--set", "nope=1")
    assert res.returncode == 2 and "nope" in res.stderr
