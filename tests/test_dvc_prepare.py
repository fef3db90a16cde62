"""`dvc repro` of the prepare stages from a clean copy of the repository; a second run is a no-op."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from umdepth.config import Params, render_params_yaml
from umdepth.schema import from_dict

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TRACKED = ["dvc.yaml", "pipelines", "profiles", "umdepth", ".dvc/config", ".dvcignore", "pyproject.toml"]


def _copy_repo(dst: Path) -> None:
    for rel in TRACKED:
        src = REPO / rel
        if not src.exists():
            continue
        if src.is_dir():
            shutil.copytree(src, dst / rel, ignore=shutil.ignore_patterns("__pycache__", "tmp", "cache"))
        else:
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def _run(cmd: list[str], cwd: Path) -> str:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "UMDEPTH_REPO_ROOT": str(cwd)}
    env.pop("DVC_ROOT", None)
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout + proc.stderr


def test_dvc_repro_prepare_then_noop(tmp_path):
    pytest.importorskip("dvc")
    from tests.test_prepare import TINY

    _copy_repo(tmp_path)
    tiny = {**TINY, "tracking": {"enabled": True}}  # the stages log to the repo's MLflow store
    (tmp_path / "params.yaml").write_text(render_params_yaml(from_dict(Params, tiny)))
    _run(["git", "init", "-q"], tmp_path)
    out = _run(["dvc", "repro", "prepare_kitti_raw", "prepare_odometry", "prepare_cityscapes"], tmp_path)
    for stage in ("prepare_kitti_raw", "prepare_odometry", "prepare_cityscapes"):
        assert f"Running stage '{stage}'" in out
        assert (tmp_path / "artifacts" / stage / "manifest.json").is_file()
    lock = yaml.safe_load((tmp_path / "dvc.lock").read_text())
    assert set(lock["stages"]) == {"prepare_kitti_raw", "prepare_odometry", "prepare_cityscapes"}
    again = _run(["dvc", "repro", "prepare_kitti_raw", "prepare_odometry", "prepare_cityscapes"], tmp_path)
    assert "Running stage" not in again
    assert (tmp_path / "mlflow.db").is_file()  # runs landed in the copy's repo store, not in cwd-relative mlruns
