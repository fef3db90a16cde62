"""The claims table (umdepth.reporting.claims): gap, spread and verdict of each claim of the paper,
from fabricated artifacts with hand-computed means and sample stds."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import pytest

from umdepth.atomic import write_json
from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.build import build_report
from umdepth.reporting.claims import ClaimDecl, declare_claims, resolve_claims
from umdepth.reporting.mapping import ReportConfig, default_mapping
from umdepth.reporting.published import load_published
from umdepth.reporting.resolve import resolve_tables

CFG = ReportConfig(seeds=(0, 1, 2), seeded_models=("manydepth", "student"))
IDS = (
    "kitti.vs_manydepth",
    "kitti.vs_teacher",
    "ablation.no_flow",
    "ablation.no_uncertainty",
    "ablation.uncertainty_no_refine",
    "ablation.no_prompt",
    "ablation.resnet34",
    "boundary.vs_manydepth",
    "boundary.vs_teacher",
    "textureless.vs_manydepth",
    "textureless.vs_teacher",
)


def _metrics(root: Path, model: str, abs_rel: float, rmse: float = 4.0, regions: dict | None = None) -> None:
    d = {
        "abs_rel": abs_rel,
        "sq_rel": 0.7,
        "rmse": rmse,
        "rmse_log": 0.17,
        "a1": 0.9,
        "a2": 0.96,
        "a3": 0.98,
        "dataset": "synthetic-KITTI",
        "resolution": [40, 12],
        "profile": "embedded",
    }
    if regions is not None:
        d["regions"] = {r: {"abs_rel": v, "count": 10} for r, v in regions.items()}
    write_json(root / "artifacts/evaluate" / model / "metrics.json", d)


def _seeded(root: Path, model: str, abs_rel, rmse=(4.0, 4.0, 4.0), boundary=None, textureless=None) -> None:
    for k, v in enumerate(abs_rel):
        regions = None if boundary is None else {"boundary": boundary[k], "textureless": textureless[k]}
        _metrics(root, f"{model}@seed{k}", v, rmse[k], regions)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("repo")
    # student: abs_rel mean 0.11 std 0.01; rmse mean 4.2 std 0.2; boundary 0.22 ± 0.02; textureless 0.33 ± 0.03
    _seeded(root, "student", (0.10, 0.11, 0.12), (4.0, 4.2, 4.4), (0.20, 0.22, 0.24), (0.30, 0.33, 0.36))
    # manydepth: abs_rel 0.14 ± 0.01; boundary 0.31 ± 0.01; textureless 0.32 ± 0.01
    _seeded(root, "manydepth", (0.13, 0.14, 0.15), boundary=(0.30, 0.31, 0.32), textureless=(0.31, 0.32, 0.33))
    _metrics(root, "teacher", 0.125)  # one run, no per-region metrics
    _seeded(root, "ablation_no_flow", (0.105, 0.110, 0.115))  # 0.11 ± 0.005
    _seeded(root, "ablation_resnet34", (0.080, 0.085, 0.090))  # 0.085 ± 0.005
    # no_prompt: better Abs Rel than the student, worse RMSE (5.0 ± 0.1): the claim reads RMSE (Sec. IV-E)
    _seeded(root, "ablation_no_prompt", (0.05, 0.05, 0.05), (4.9, 5.0, 5.1))
    _metrics(root, "ablation_uncertainty_no_refine@seed0", 0.2)  # seeds 1, 2 missing
    # ablation_no_uncertainty: not run
    result = build_report(default_mapping(CFG), root / "artifacts", root / "reports")
    rows = list(csv.DictReader(io.StringIO((root / "reports/tables.csv").read_text())))
    claims = {r["claim_id"]: r for r in rows if r["kind"] == "claim"}
    return root, result, claims


def test_claims_are_declared_from_the_mapping():
    claims = declare_claims(default_mapping(CFG))
    assert tuple(c.id for c in claims) == IDS
    by_id = {c.id: c for c in claims}
    assert [by_id[i].column for i in ("ablation.no_flow", "ablation.no_uncertainty", "ablation.no_prompt")] == [
        "abs_rel",
        "rmse",
        "rmse",
    ]
    assert "Sec. IV-E names RMSE" in by_id["ablation.no_prompt"].note and not by_id["ablation.no_flow"].note
    assert (by_id["ablation.resnet34"].model_a, by_id["ablation.resnet34"].model_b) == ("student", "ablation_resnet34")
    assert (by_id["boundary.vs_teacher"].table, by_id["boundary.vs_teacher"].column) == ("regions", "boundary")


def test_every_claim_is_a_csv_line_with_its_verdict(built):
    _, _, claims = built
    assert tuple(claims) == IDS
    assert {i: c["verdict"] for i, c in claims.items()} == {
        "kitti.vs_manydepth": "supported",
        "kitti.vs_teacher": "unknown",
        "ablation.no_flow": "within noise",
        "ablation.no_uncertainty": "not run",
        "ablation.uncertainty_no_refine": "unknown",
        "ablation.no_prompt": "supported",
        "ablation.resnet34": "contradicted",
        "boundary.vs_manydepth": "supported",
        "boundary.vs_teacher": "unknown",
        "textureless.vs_manydepth": "within noise",
        "textureless.vs_teacher": "unknown",
    }


def _num(row: dict, key: str) -> float:
    return float(row[key])


@pytest.mark.parametrize(
    ("cid", "metric", "gap", "spread", "n_a", "n_b"),
    [
        ("kitti.vs_manydepth", "abs_rel", 0.14 - 0.11, 0.01 + 0.01, "3", "3"),  # 0.03 > 0.02: supported
        ("ablation.no_flow", "abs_rel", 0.11 - 0.11, 0.01 + 0.005, "3", "3"),  # |0| <= 0.015: within noise
        ("ablation.resnet34", "abs_rel", 0.085 - 0.11, 0.01 + 0.005, "3", "3"),  # -0.025, |.| > 0.015: contradicted
        ("ablation.no_prompt", "rmse", 5.0 - 4.2, 0.2 + 0.1, "3", "3"),  # 0.8 > 0.3: supported
        ("boundary.vs_manydepth", "boundary", 0.31 - 0.22, 0.02 + 0.01, "3", "3"),  # 0.09 > 0.03: supported
        ("textureless.vs_manydepth", "textureless", 0.32 - 0.33, 0.03 + 0.01, "3", "3"),  # |-0.01| <= 0.04
    ],
)
def test_gap_and_spread_equal_the_hand_computation(built, cid, metric, gap, spread, n_a, n_b):
    _, _, claims = built
    c = claims[cid]
    assert c["metric"] == metric and c["column"] == metric
    assert _num(c, "gap") == pytest.approx(gap, abs=1e-12)
    assert _num(c, "spread") == pytest.approx(spread, abs=1e-12)
    assert (c["n_a"], c["n_b"]) == (n_a, n_b)
    assert _num(c, "spread") == pytest.approx(_num(c, "std_a") + _num(c, "std_b"), abs=1e-15)


def test_values_per_side_are_the_seed_mean_and_sample_std(built):
    _, _, claims = built
    c = claims["kitti.vs_manydepth"]
    assert c["side_a"] == "UM-Depth (ours)" and c["side_b"] == "ManyDepth-like"
    assert _num(c, "mean_a") == pytest.approx(0.11, abs=1e-12) and _num(c, "std_a") == pytest.approx(0.01, abs=1e-12)
    assert _num(c, "mean_b") == pytest.approx(0.14, abs=1e-12) and _num(c, "std_b") == pytest.approx(0.01, abs=1e-12)
    # RMSE of the student: (4.0, 4.2, 4.4), sample std sqrt((0.04 + 0 + 0.04) / 2) = 0.2
    p = claims["ablation.no_prompt"]
    assert _num(p, "mean_a") == pytest.approx(4.2) and _num(p, "std_a") == pytest.approx(math.sqrt(0.04))


def test_one_run_is_unknown_and_names_the_side(built):
    _, _, claims = built
    t = claims["kitti.vs_teacher"]
    assert t["display"] == "unknown (one run: Monodepth2-like (teacher))"
    assert _num(t, "gap") == pytest.approx(0.125 - 0.11, abs=1e-12) and t["spread"] == "" and t["std_b"] == ""
    assert (t["n_a"], t["n_b"]) == ("3", "1")
    u = claims["ablation.uncertainty_no_refine"]  # 1 of 3 seed artifacts present
    assert u["display"] == "unknown (one run: w/ Uncertainty (no refine))" and u["n_b"] == "1"


def test_missing_artifacts_are_not_run_and_a_missing_value_unknown(built):
    _, _, claims = built
    n = claims["ablation.no_uncertainty"]
    assert n["display"] == "not run (w/o Uncertainty (no refine))"
    assert n["gap"] == n["spread"] == "" and (n["n_a"], n["n_b"]) == ("3", "0")
    r = claims["boundary.vs_teacher"]  # the teacher's artifact has no per-region metrics
    assert r["display"] == "unknown (Monodepth2-like (teacher): no key)" and r["gap"] == ""


def test_markdown_section_states_the_rule_and_shows_mean_std(built):
    root, _, _ = built
    md = (root / "reports/tables.md").read_text()
    assert "## Claims of the paper" in md
    section = md.split("## Claims of the paper")[1].split("\n## ")[0]
    assert md.index("## Claims of the paper") < md.index("## Warnings")
    assert "'within noise' when |gap| ≤ spread" in section
    line = next(ln for ln in section.splitlines() if ln.startswith("| kitti.vs_manydepth |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[3] == "UM-Depth (ours): 0.110 ± 0.010 (n=3)"
    assert cells[4] == "ManyDepth-like: 0.140 ± 0.010 (n=3)"
    assert cells[5:8] == ["+0.0300", "0.0200", "supported"]
    partial = next(ln for ln in section.splitlines() if ln.startswith("| ablation.uncertainty_no_refine |"))
    assert "w/ Uncertainty (no refine): 0.200 (n=1/3)" in partial
    prompt = next(ln for ln in section.splitlines() if ln.startswith("| ablation.no_prompt |"))
    assert "RMSE ↓" in prompt and "Sec. IV-E names RMSE" in prompt


def test_latex_has_the_claims_table(built):
    root, result, _ = built
    tex = (root / "reports/tables.tex").read_text()
    block = tex.split(r"\label{tab:umdepth_claims}")[1].split(r"\end{table*}")[0]
    assert r"\umdepthfit{\begin{tabular}" in block and r"\bottomrule" in block
    assert r"kitti.\allowbreak{}vs\_\allowbreak{}manydepth & " in block and "$\\pm$" in block
    assert tex.count(r"\begin{table*}") == tex.count(r"\end{table*}")
    if result.latex_log is not None:  # pdflatex installed: the claims compiled, every id wrapped inside its column
        assert (root / "reports/tables.pdf").is_file() and "Overfull" not in result.latex_log


def test_no_artifacts_gives_not_run_for_every_claim(tmp_path):
    mapping = default_mapping(CFG)
    warnings: list[str] = []
    tables = resolve_tables(mapping, ArtifactStore(tmp_path / "artifacts"), load_published(), warnings)
    results = resolve_claims(declare_claims(mapping), mapping, tables)
    assert [r.verdict for r in results] == ["not run"] * len(IDS)
    assert all(r.gap is None and r.spread is None for r in results)


def test_a_claim_is_declared_only_where_the_mapping_has_both_rows(tmp_path):
    mapping = default_mapping(ReportConfig(kitti_rows=(), region_models=("teacher", "student")))
    ids = [c.id for c in declare_claims(mapping)]
    assert ids == [i for i in IDS if i.startswith("ablation.")] + ["boundary.vs_teacher", "textureless.vs_teacher"]


def test_a_side_without_a_declared_row_is_not_run(tmp_path):
    mapping = default_mapping(ReportConfig(kitti_rows=()))
    decl = ClaimDecl("kitti.vs_manydepth", "UM-Depth beats {b}", "I", "abs_rel", "student", "manydepth", "Table I")
    tables = resolve_tables(mapping, ArtifactStore(tmp_path / "artifacts"), load_published(), [])
    (r,) = resolve_claims([decl], mapping, tables)
    assert r.verdict == "not run" and "no row of model 'manydepth' in table I" in r.b.source
    assert r.decl.statement == "UM-Depth beats 'manydepth'"
