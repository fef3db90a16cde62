"""A scratch copy of the repository for end-to-end `dvc repro` tests, and a command runner for it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TRACKED = [
    "dvc.yaml",
    "pipelines",
    "profiles",
    "umdepth",
    ".dvc/config",
    ".dvc/plots",
    ".dvcignore",
    ".gitignore",
    "pyproject.toml",
    "dvc_plots",
]


def copy_repo(dst: Path) -> None:
    """Copy what the stages need (code, graph, profiles, DVC config) into ``dst``."""
    for rel in TRACKED:
        src = REPO / rel
        if not src.exists():
            continue
        if src.is_dir():
            shutil.copytree(src, dst / rel, ignore=shutil.ignore_patterns("__pycache__", "tmp", "cache"))
        else:
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def stage_env(root: Path) -> dict[str, str]:
    """The environment of a command in the copy: this venv first on PATH, the copy as the repo root."""
    env = {
        **os.environ,
        "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
        "UMDEPTH_REPO_ROOT": str(root),
        "OMP_WAIT_POLICY": "PASSIVE",
    }
    for key in ("DVC_ROOT", "MLFLOW_TRACKING_URI", "UMDEPTH_DEBUG"):
        env.pop(key, None)
    return env


def try_run(cmd: list[str], cwd: Path, *, timeout: float = 1500) -> subprocess.CompletedProcess:
    """Run ``cmd`` in the copy (see :func:`stage_env`) and return the process, whatever its exit status."""
    return subprocess.run(cmd, cwd=cwd, env=stage_env(cwd), capture_output=True, text=True, timeout=timeout)


def run(cmd: list[str], cwd: Path, *, timeout: float = 600) -> str:
    """:func:`try_run`, asserting success; returns stdout + stderr."""
    proc = try_run(cmd, cwd, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout + proc.stderr
