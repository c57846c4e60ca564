"""The package layering (``.importlinter``) holds on the tree, and breaking it is caught.

The second test copies the sources into a temporary folder, adds an upward import (the
fleet importing the API) and a circle between two API domains, and runs the same check
there: it must fail and name both imports, so the check is shown to bite.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Beside the interpreter running the tests: the venv's own script.
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"
PACKAGES = ("kit", "sim_fleet", "viewer", "backend", "workers", "bots", "cli")


def _lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    # PYTHONPATH first, so the packages are found in ``cwd`` and not in the editable install.
    env = {**os.environ, "PYTHONPATH": str(cwd)}
    command = [str(LINT_IMPORTS) if LINT_IMPORTS.exists() else "lint-imports", "--no-cache"]
    return subprocess.run(
        command, cwd=cwd, env=env, capture_output=True, text=True, timeout=120, check=False
    )


def test_the_tree_keeps_every_contract() -> None:
    result = _lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def _copy_sources(target: Path) -> None:
    shutil.copy(ROOT / ".importlinter", target / ".importlinter")
    for package in PACKAGES:
        shutil.copytree(
            ROOT / package,
            target / package,
            ignore=lambda folder, names: [
                n for n in names if not n.endswith(".py") and not (Path(folder) / n).is_dir()
            ],
        )


def _append(path: Path, line: str) -> None:
    path.write_text(path.read_text() + f"\n{line}\n")


def test_an_upward_import_and_a_circle_fail_the_check(tmp_path: Path) -> None:
    _copy_sources(tmp_path)
    # Upward: the fleet reaching into the API's database module.
    _append(tmp_path / "sim_fleet" / "bus.py", "from backend import db  # noqa: E402")
    # A circle: the teleop domain already imports the fleet domain.
    _append(tmp_path / "backend" / "fleet" / "service.py", "import backend.teleop.router")

    result = _lint_imports(tmp_path)

    out = result.stdout
    assert result.returncode == 1, out + result.stderr
    assert "Layers: cli | bots | workers | backend | sim_fleet | kit" in out
    assert "The fleet does not import the API" in out
    assert "sim_fleet.bus -> backend.db" in out
    assert "No new import circles between the API's domain packages BROKEN" in out
    circles = out.split("No new import circles between the API's domain packages\n", 1)[-1]
    assert "No cycles are allowed in backend." in circles
    assert ".fleet -> .teleop" in circles
