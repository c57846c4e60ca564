"""A separate python environment with LeRobot 0.4.4 for the consumer test.

LeRobot 0.4.4 pins ``torch<2.11``; this project runs a newer CPU torch, so LeRobot is
installed with ``--no-deps`` into its own venv, ``.venv-lerobot/`` (git-ignored, kept
between runs; delete it to rebuild), with only what its dataset metadata and parquet
loading import. torch itself is not installed there: a ``.pth`` file puts the project
venv's site-packages after the environment's own, so LeRobot uses the project's CPU torch
and nothing else comes from the project. torchvision is left out (see `lerobot_driver`).
"""

from __future__ import annotations

import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
ENV_DIR = ROOT / ".venv-lerobot"
NO_DEPS = ("lerobot==0.4.4", "accelerate>=1.10,<2")
# What lerobot.datasets imports, in the ranges LeRobot 0.4.4 declares.
DEPENDENCIES = (
    "datasets>=4.0,<5",
    "huggingface-hub>=0.34.2,<0.36",
    "packaging>=24.2,<26",
    "pyarrow>=21",
    "pandas>=2",
    "numpy>=2",
    "pillow>=10",
    "av>=15",
    "psutil",
    "pyyaml",
    "safetensors",
)
STAMP = ENV_DIR / ".installed"


class RegistryUnreachable(Exception):
    """pip could not reach the package registry."""


def _pip(python: Path, *args: str) -> None:
    done = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", *args],
        capture_output=True,
        text=True,
        timeout=900,
    )
    if done.returncode != 0:
        text = done.stderr + done.stdout
        if any(s in text for s in ("No matching distribution", "Could not find a version")):
            raise RegistryUnreachable(text.strip().splitlines()[-1])
        raise RuntimeError(f"pip install {' '.join(args)} failed:\n{text}")


def lerobot_python() -> Path:
    """The environment's python, created on first use (a few minutes; pip from the registry).

    Raises RegistryUnreachable when the packages cannot be fetched.
    """
    python = ENV_DIR / "bin" / "python"
    wanted = "\n".join((*NO_DEPS, *DEPENDENCIES))
    if STAMP.exists() and STAMP.read_text() == wanted and python.exists():
        return python
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(ENV_DIR)], check=True)
    _pip(python, *DEPENDENCIES)
    _pip(python, "--no-deps", *NO_DEPS)
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    project_site = sysconfig.get_paths()["purelib"]
    Path(purelib, "zz_project_torch.pth").write_text(project_site + "\n")
    STAMP.write_text(wanted)
    return python
