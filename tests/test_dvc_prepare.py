"""`dvc repro` of the prepare stages from a clean copy of the repository; a second run is a no-op."""

from __future__ import annotations

import pytest
import yaml

from tests.repo_copy import copy_repo as _copy_repo
from tests.repo_copy import run as _run
from umdepth.config import Params, render_params_yaml
from umdepth.schema import from_dict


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
