"""The report's Mechanisms section: exact values from fabricated evaluations, n/a and not run, the CSV lines;
the refinement's Abs Rel on M_u (eqs. (19)-(22)) by hand."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from umdepth.atomic import write_json
from umdepth.evaluation.depth_protocol import depth_eval_config
from umdepth.evaluation.mechanisms import refinement_effect
from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.mapping import MeasuredRow, ReportMapping
from umdepth.reporting.mechanisms_table import (
    MECHANISM_GROUPS,
    mechanisms_csv_rows,
    mechanisms_markdown,
    resolve_mechanisms,
)


def _mech(p: float, r: float, iou: float, pre: float, post: float, ause: float) -> dict:
    agree = {"precision": p, "recall": r, "iou": iou, "tp": 1, "fp": 1, "fn": 1}
    return {
        "motion": {
            "run": dict(agree),
            "oracle": {**agree, "iou": iou + 0.5},
            "truth_run": {**agree, "iou": iou + 0.1},
            "truth_oracle": {**agree, "precision": 0.9, "recall": 0.8, "iou": 0.75},
        },
        "refine": {"abs_rel_pre": pre, "abs_rel_post": post, "gain": pre - post, "pixels": 10, "n_images": 2},
        "uncertainty": {
            "pre": {"ause_abs_rel": ause, "aurg_abs_rel": 0.01},
            "post": {"ause_abs_rel": ause / 2, "aurg_abs_rel": 0.02},
        },
    }


def _regions(dynamic: float) -> dict:
    return {r: {"abs_rel": v, "count": 5} for r, v in {"dynamic": dynamic, "boundary": 0.3, "static": 0.1}.items()}


@pytest.fixture
def tree(tmp_path):
    ev = tmp_path / "evaluate"
    write_json(
        ev / "student@seed0/metrics.json",
        {"mechanisms": _mech(0.5, 0.25, 0.2, 0.4, 0.3, 0.08), "regions": _regions(0.2)},
    )
    write_json(
        ev / "student@seed1/metrics.json",
        {"mechanisms": _mech(0.7, 0.75, 0.4, 0.6, 0.3, 0.04), "regions": _regions(0.4)},
    )
    # an older evaluation of an ablation: no "mechanisms", and its regions lack texture-less
    write_json(ev / "ablation_no_refine@seed0/metrics.json", {"abs_rel": 0.1, "regions": _regions(0.3)})
    mapping = ReportMapping(
        (
            MeasuredRow("IV", "UM-Depth (ours)", "student", "synthetic-KITTI", seeds=(0, 1)),
            MeasuredRow("IV", "w/o Refine", "ablation_no_refine", "synthetic-KITTI", seeds=(0, 1)),
            MeasuredRow("IV", "w/o Prompt", "ablation_no_prompt", "synthetic-KITTI"),
            MeasuredRow("I", "ManyDepth", "manydepth", "synthetic-KITTI"),
        )
    )
    return mapping, ArtifactStore(tmp_path)


def test_lines_per_seed_and_mean_with_exact_values(tree):
    lines = resolve_mechanisms(*tree)
    assert [(ln.label, ln.seed, ln.kind, ln.found) for ln in lines] == [
        ("UM-Depth (ours)", "0", "seed", True),
        ("UM-Depth (ours)", "1", "seed", True),
        ("UM-Depth (ours)", "mean ± std", "mean", True),
        ("w/o Refine", "0", "seed", True),
        ("w/o Refine", "1", "seed", False),
        ("w/o Refine", "mean ± std", "mean", True),
        ("w/o Prompt", "-", "seed", False),
    ]  # Table I rows are not part of the section
    s0, s1, mean = lines[0].values, lines[1].values, lines[2].values
    assert s0["mflow_run_precision"] == 0.5 and s1["mflow_oracle_iou"] == pytest.approx(0.9)
    assert mean["mflow_run_recall"].mean == pytest.approx(0.5)
    assert mean["mflow_run_recall"].std == pytest.approx(math.sqrt(0.125))  # (0.25, 0.75): sample std
    assert mean["refine_abs_rel_pre"].mean == pytest.approx(0.5) and mean["refine_abs_rel_post"].std == 0.0
    assert mean["ause_post"].mean == pytest.approx(0.03) and mean["region_dynamic"].mean == pytest.approx(0.3)
    assert s0["region_textureless"] is None and mean["region_textureless"] is None
    abl = lines[5].values
    assert abl["mflow_run_iou"] is None and abl["region_dynamic"].n == 1 and abl["region_dynamic"].std is None


def test_markdown_prints_n_a_and_not_run_and_mean_pm_std(tree):
    text = mechanisms_markdown(resolve_mechanisms(*tree))
    assert text.startswith("## Mechanisms\n")
    assert text.count("### Mechanisms: ") == len(MECHANISM_GROUPS)
    rows = [ln for ln in text.splitlines() if ln.startswith("| UM-Depth (ours) | mean ± std |")]
    # motion: P (0.5, 0.7), R (0.25, 0.75), IoU (0.2, 0.4); oracle IoU (0.7, 0.9)
    assert rows[0] == (
        "| UM-Depth (ours) | mean ± std | 0.600 ± 0.141 | 0.500 ± 0.354 | 0.300 ± 0.141 | 0.600 ± 0.141 "
        "| 0.500 ± 0.354 | 0.800 ± 0.141 | evaluate/student@seed0/metrics.json; evaluate/student@seed1/metrics.json |"
    )
    # true depth and pose: run-flow IoU (0.3, 0.5), oracle P / R / IoU constant
    assert rows[1].split(" | ")[4:8] == ["0.400 ± 0.141", "0.900 ± 0.000", "0.800 ± 0.000", "0.750 ± 0.000"]
    assert rows[2].split(" | ")[2:8] == ["0.500 ± 0.141", "0.300 ± 0.000", "0.060 ± 0.028", "0.030 ± 0.014",
                                        "0.010 ± 0.000", "0.020 ± 0.000"]  # fmt: skip
    assert rows[3].split(" | ")[2:7] == ["0.300 ± 0.141", "0.300 ± 0.000", "0.100 ± 0.000", "n/a", "n/a"]
    refine = [ln for ln in text.splitlines() if ln.startswith("| w/o Refine | 0 |")]
    assert refine[0].split(" | ")[2:5] == ["n/a", "n/a", "n/a"]
    assert refine[3].split(" | ")[2:6] == ["0.300", "0.300", "0.100", "n/a"]
    missing = [ln for ln in text.splitlines() if ln.startswith("| w/o Refine | 1 |")]
    assert missing[0].split(" | ")[2] == "not run"
    assert [ln for ln in text.splitlines() if ln.startswith("| w/o Refine | mean ± std |")][3].split(" | ")[2] == (
        "0.300 (n=1)"
    )
    assert mechanisms_markdown([]) == ""


def test_csv_rows_carry_full_precision_and_status(tree):
    from umdepth.reporting.tables import CSV_FIELDS

    rows = mechanisms_csv_rows(resolve_mechanisms(*tree))
    assert all(set(r) <= set(CSV_FIELDS) for r in rows)
    by = {(r["row"], r["column"]): r for r in rows}
    r = by[("UM-Depth (ours)", "mflow_run_recall")]
    assert (r["kind"], float(r["value"]), float(r["std"]), r["n_seeds"], r["status"]) == (
        "mean",
        0.5,
        math.sqrt(0.125),
        "2",
        "ok",
    )
    assert by[("UM-Depth (ours) @seed0", "ause_pre")]["value"] == "0.08"
    assert by[("UM-Depth (ours) @seed0", "ause_pre")]["metric"] == "mechanisms.uncertainty.pre.ause_abs_rel"
    assert by[("w/o Refine @seed0", "refine_abs_rel_pre")]["status"] == "n/a"
    assert by[("w/o Refine @seed1", "refine_abs_rel_pre")]["status"] == "not run"
    assert by[("w/o Prompt", "region_static")]["display"] == "not run"


def test_the_report_writes_the_section_and_its_csv_lines(tree, tmp_path):
    from umdepth.reporting.build import build_report

    mapping, store = tree
    result = build_report(mapping, store.root, tmp_path / "reports", published={})
    md = (result.out_dir / "tables.md").read_text()
    assert "## Mechanisms" in md and md.index("## Mechanisms") < md.index("## Warnings")
    lines = list(csv.DictReader(io.StringIO((result.out_dir / "tables.csv").read_text())))
    mech = [ln for ln in lines if ln["table"] == "mechanisms"]
    n_cols = sum(len(cols) for _, cols in MECHANISM_GROUPS)
    assert len(mech) == 7 * n_cols
    assert {ln["row"] for ln in mech} >= {"UM-Depth (ours)", "UM-Depth (ours) @seed1", "w/o Prompt"}


def test_refinement_effect_on_the_mask_by_hand():
    """Image 0: gt 10 everywhere; D (eq. (22)) right, D_pre doubled everywhere and 4x on the one M_u pixel: the
    protocol's median scaling of D_pre (ratio 1/2, from all its valid pixels) leaves an error of 100 % there.
    Image 1 has no M_u pixel and counts for nothing."""
    gt = np.full((2, 2, 2), 10.0)
    post = np.full((2, 2, 2), 10.0, np.float32)
    pre = np.full((2, 2, 2), 20.0, np.float32)
    pre[0, 1, 1] = 40.0
    post[1] = 12.0
    mask = np.zeros((2, 2, 2), bool)
    mask[0, 1, 1] = True
    out = refinement_effect(gt, 1.0 / pre, 1.0 / post, mask, depth_eval_config("dense"))
    assert out == pytest.approx({"abs_rel_pre": 1.0, "abs_rel_post": 0.0, "gain": 1.0, "pixels": 1, "n_images": 1})
    none = refinement_effect(gt, 1.0 / pre, 1.0 / post, np.zeros_like(mask), depth_eval_config("dense"))
    assert math.isnan(none["abs_rel_pre"]) and none["pixels"] == 0 and none["n_images"] == 0
