"""dvc.yaml's code deps are the import graph of each stage's entry: exact both ways."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from umdepth.stages import graph

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def stages() -> dict[str, dict]:
    dvc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    return {name: st.get("do", st) for name, st in dvc["stages"].items()}


def _lists(deps: list[str], path: str) -> bool:
    """``path`` is a dep itself or inside a folder dep."""
    return any(path == d or path.startswith(d.rstrip("/") + "/") for d in deps)


def test_committed_dvc_yaml_has_the_derived_code_deps():
    text = (ROOT / "dvc.yaml").read_text()
    assert graph.update_dvc_yaml(text) == text, "run `python -m umdepth.stages.graph` and commit dvc.yaml"


def test_every_stage_has_an_entry_and_lists_it_alone(stages):
    for name, st in stages.items():
        entry = graph.stage_entry(st["cmd"])
        assert entry is not None, name
        own = [d for d in st["deps"] if d.startswith("pipelines/")]
        assert own == [entry.replace(".", "/") + ".py"], (name, own)


def test_report_tables_touch_only_the_report_stage(stages):
    listing = sorted(n for n, st in stages.items() if _lists(st["deps"], "umdepth/reporting/mapping.py"))
    assert listing == ["report"]


def test_report_lists_what_it_reads(stages):
    for path in (
        "umdepth/tracking.py",
        "umdepth/stages/runs.py",
        "umdepth/stages/report.py",
        "umdepth/reporting/published_tables.yaml",
    ):
        assert _lists(stages["report"]["deps"], path), path


def test_the_renderer_and_the_prepare_logic_are_deps_of_the_prepare_stages_alone(stages):
    # the stages below read the prepared folders (and their manifests), whose DVC hashes carry any change
    prepare = {"prepare_kitti_raw", "prepare_odometry", "prepare_cityscapes"}
    for path in ("umdepth/data/prepare.py", "umdepth/data/synthetic/world.py", "umdepth/data/synthetic/render.py"):
        listing = {n for n, st in stages.items() if _lists(st["deps"], path)}
        assert listing == prepare, (path, sorted(listing))
    manifest = {n for n, st in stages.items() if _lists(st["deps"], "umdepth/data/manifest.py")}
    assert manifest >= prepare | {"train_teacher", "train_student", "evaluate"}


def test_depth_protocol_reaches_evaluation_not_training(stages):
    protocol = "umdepth/evaluation/depth_protocol.py"
    for name, st in stages.items():
        if name.startswith("evaluate"):
            assert _lists(st["deps"], protocol), name
        elif name.startswith("train") and name != "train_odometry":
            # training-time validation is excluded: it does not change the weights (graph.EXCLUDED)
            assert not _lists(st["deps"], protocol), name
            assert not _lists(st["deps"], "umdepth/training/validation.py"), name
    # train_odometry chains its test trajectories with umdepth.evaluation.odometry (the package imports the rest)
    assert graph.why("pipelines.train_odometry", "umdepth.evaluation.odometry") is not None


def test_no_training_stage_lists_another_stage_entry(stages):
    for name, st in stages.items():
        if name.startswith("train"):
            entries = [d for d in st["deps"] if d.startswith("pipelines/")]
            assert len(entries) == 1, (name, entries)


def test_non_kitti_runs_do_not_read_kitti_raw(stages):
    from umdepth.config import available_profiles, profile_params

    for name in ("train_odometry", "train_cityscapes", "train_cityscapes_baseline"):
        assert "artifacts/prepare_kitti_raw" not in stages[name]["deps"], name
    for profile in available_profiles(ROOT / "params.yaml"):
        params = profile_params(profile, ROOT / "params.yaml")
        # only a validating run reads the KITTI val split; these runs have none (stages.train refuses one)
        assert params.training.odometry.validation is None and params.training.cityscapes.validation is None, profile


def test_graph_follows_lazy_imports_and_lazy_exports(tmp_path):
    pkg = tmp_path / "umdepth"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text('_EXPORTS = {"thing": "heavy"}\n')
    (pkg / "sub" / "heavy.py").write_text("thing = 1\n")
    (pkg / "sub" / "light.py").write_text("")
    (pkg / "leaf.py").write_text("")
    (pkg / "main.py").write_text("def f():\n    from umdepth.sub import thing\n    from . import leaf\n")
    assert graph.closure("umdepth.main", root=tmp_path) == {
        "umdepth",
        "umdepth.main",
        "umdepth.sub",
        "umdepth.sub.heavy",
        "umdepth.leaf",
    }
    assert graph.closure("umdepth.main", excluded=["umdepth.sub.heavy"], root=tmp_path) == {
        "umdepth",
        "umdepth.main",
        "umdepth.sub",
        "umdepth.leaf",
    }


def test_deriving_the_graph_imports_no_torch():
    code = (
        "import sys, json; from umdepth.stages import graph; graph.code_deps('pipelines.train_student'); "
        "print(json.dumps([m for m in ('torch', 'cv2', 'mlflow') if m in sys.modules]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
