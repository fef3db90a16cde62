"""A scratch copy of the repository for end-to-end `dvc repro` tests, and a command runner for it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TRACKED = ["dvc.yaml", "pipelines", "profiles", "umdepth", ".dvc/config", ".dvcignore", "pyproject.toml", "dvc_plots"]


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


def run(cmd: list[str], cwd: Path, *, timeout: float = 600) -> str:
    """Run ``cmd`` in the copy with this venv first on PATH and the copy as the repo root; assert success."""
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "UMDEPTH_REPO_ROOT": str(cwd), "OMP_WAIT_POLICY": "PASSIVE"}
    env.pop("DVC_ROOT", None)
    env.pop("MLFLOW_TRACKING_URI", None)
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout + proc.stderr
