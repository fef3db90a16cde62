"""umdepth.config is the one definition of every params section and imports nothing heavy."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "mlflow", "cv2", "kornia", "umdepth.data.prepare")


def _loaded_after(body: str) -> list[str]:
    code = f"import sys, json\n{body}\nprint(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "body",
    [
        "import umdepth.config; umdepth.config.load_params('params.yaml')",
        "from umdepth.cli import main; assert main(['config', 'check']) == 0",
    ],
)
def test_loading_params_imports_no_heavy_module(body):
    assert _loaded_after(body) == []


#: umdepth modules the config package may import (lazily): leaves of the standard library only, so
#: no circle and no heavy import can come through them (checked below).
STDLIB_LEAVES = ("umdepth.paths", "umdepth.atomic")


def _imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
    return names


def _stdlib(name: str) -> bool:
    return name.split(".")[0] in sys.stdlib_module_names or name == "__future__"


def test_stdlib_leaves_import_only_the_standard_library():
    for leaf in STDLIB_LEAVES:
        path = ROOT / (leaf.replace(".", "/") + ".py")
        top_level = [n for n in _imports(path) if not _stdlib(n)]
        # atomic.torch_save / save_npz import torch / numpy inside the function that needs them
        assert set(top_level) <= {"numpy", "torch"}, f"{leaf}: imports {top_level}"
        assert not [n for n in top_level if n.startswith("umdepth")]


def test_config_package_imports_only_stdlib_yaml_and_itself():
    allowed_third_party = {"yaml"}
    for path in sorted((ROOT / "umdepth" / "config").glob("*.py")):
        for name in _imports(path):
            top = name.split(".")[0]
            if top == "umdepth":
                assert name.startswith("umdepth.config") or name in STDLIB_LEAVES, f"{path.name}: imports {name}"
            else:
                assert _stdlib(name) or top in allowed_third_party, f"{path.name}: imports {name}"


def test_old_names_are_the_config_package_classes():
    import umdepth.config as config
    from umdepth.config import evaluation, models, objective, report, sections, training
    from umdepth.data.augment import AugmentConfig
    from umdepth.evaluation.depth_protocol import DepthEvalConfig
    from umdepth.losses.objective import ObjectiveConfig
    from umdepth.losses.triplet import TripletConfig
    from umdepth.models.build import StudentConfig
    from umdepth.models.encoders import EncoderConfig
    from umdepth.reporting.mapping import ReportConfig
    from umdepth.schema import ConfigError
    from umdepth.stages.sections import StudentRunConfig
    from umdepth.tracking import TrackingConfig
    from umdepth.training.config import TrainConfig
    from umdepth.training.validation import ValidationConfig

    assert (
        AugmentConfig is training.AugmentConfig
        and TrainConfig is training.TrainConfig
        and ValidationConfig is training.ValidationConfig
    )
    assert DepthEvalConfig is evaluation.DepthEvalConfig
    assert ObjectiveConfig is objective.ObjectiveConfig and TripletConfig is objective.TripletConfig
    assert StudentConfig is models.StudentConfig and EncoderConfig is models.EncoderConfig
    assert ReportConfig is report.ReportConfig and TrackingConfig is config.TrackingConfig
    assert StudentRunConfig is sections.StudentRunConfig
    assert ConfigError is config.ConfigError
