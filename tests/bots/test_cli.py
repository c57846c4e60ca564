"""``dfactory bot`` as a user runs it: a real process against the real API and shard."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from backend.config import Settings
from tests.services import ApiServer

DFACTORY = [sys.executable, "-m", "cli"]


def _env(settings: Settings) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    env.update(
        DFACTORY_DATABASE_URL=settings.database_url,
        DFACTORY_REDIS_URL=str(settings.redis_url),
        DFACTORY_STORAGE_DIR=str(settings.storage_dir),
        DFACTORY_SECRET_KEY=settings.secret_key,
    )
    return env


def test_bot_command_runs_a_tutor_and_prints_its_summary(
    api: ApiServer, settings: Settings, fleet: subprocess.Popen[bytes], tmp_path: Path
) -> None:
    args = ["bot", "--count", "1", "--task", "pick_place", "--url", api.url, "--seed", "10"]
    result = subprocess.run(
        [*DFACTORY, *args], env=_env(settings), cwd=tmp_path, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["sessions"] == 1 and summary["errors"] == 0
    assert summary["episodes_finished"] == summary["episodes_registered"] == 1
    assert summary["commands_per_s"] > 20


def test_bot_command_refuses_an_unknown_task_and_lists_the_valid_ones(
    settings: Settings, tmp_path: Path
) -> None:
    result = subprocess.run(
        [*DFACTORY, "bot", "--task", "juggle"], env=_env(settings), cwd=tmp_path,
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert "unknown task 'juggle'" in result.stderr and "pick_place" in result.stderr


def test_bot_labeler_command_refuses_an_unknown_kind_and_lists_the_valid_ones(
    settings: Settings, tmp_path: Path
) -> None:
    result = subprocess.run(
        [*DFACTORY, "bot-labeler", "--kinds", "mcq,stars"], env=_env(settings), cwd=tmp_path,
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert "'mcq,stars'" in result.stderr and "comparison" in result.stderr
