"""The report generator (umdepth.reporting): published numbers vs the paper, tables from artifacts,
seeds, missing artifacts, LaTeX structure, figures, CLI."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from umdepth.atomic import write_json, write_text
from umdepth.reporting.artifacts import ArtifactStore, normalise_resolution
from umdepth.reporting.build import build_report
from umdepth.reporting.figures import error_map, read_training_log
from umdepth.reporting.mapping import (
    TABLES,
    FigureSpec,
    MeasuredRow,
    QualitativeSpec,
    ReportConfig,
    ReportMapping,
    default_mapping,
    load_mapping,
    mapping_to_yaml,
)
from umdepth.reporting.paper_tex import (
    brace_balance_errors,
    column_count,
    find_tables,
    parse_tabular_rows,
    table_by_label,
)
from umdepth.reporting.published import PublishedError, check_against_paper, load_published
from umdepth.reporting.resolve import resolve_tables
from umdepth.reporting.seeds import aggregate, compare
from umdepth.schema import ConfigError

PAPER = Path(__file__).resolve().parents[2] / "shared/paper/um-depth.tex"
needs_paper = pytest.mark.skipif(
    not PAPER.is_file(), reason=f"paper source {PAPER} absent (CI keeps a copy of shared/ beside the clone)"
)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ---- published numbers vs the paper -------------------------------------------------------------


@needs_paper
def test_published_yaml_equals_the_paper_tables():
    assert check_against_paper(PAPER.read_text(encoding="utf-8")) == []
    pub = load_published()
    assert {t: len(v.rows) for t, v in pub.items()} == {"I": 26, "II": 8, "III": 7, "IV": 6}


@needs_paper
def test_paper_check_fails_on_a_changed_number_flag_or_row():
    tex = PAPER.read_text(encoding="utf-8")
    errs = check_against_paper(tex.replace("& 0.148 ", "& 0.149 ", 1))
    assert len(errs) == 1 and "Ranjan" in errs[0] and "abs_rel" in errs[0] and "'0.149'" in errs[0]
    # A value inside \textbf{} (Table III, UM-Depth seq 09 t_err) is compared too.
    errs = check_against_paper(tex.replace(r"\textbf{4.90}", r"\textbf{4.91}"))
    assert len(errs) == 1 and "09.t_err" in errs[0]
    pub = load_published()
    t2 = pub["II"]
    pub["II"] = replace(t2, rows=(replace(t2.rows[0], train="M S"), *t2.rows[1:]))
    errs = check_against_paper(tex, pub)
    assert len(errs) == 1 and "InstaDM" in errs[0] and "train flags" in errs[0]
    dropped = load_published()
    dropped["IV"] = replace(dropped["IV"], rows=dropped["IV"].rows[:-1])
    assert any("6 data rows, the YAML 5" in e for e in check_against_paper(tex, dropped))


def test_published_yaml_is_package_data_and_matches_the_table_columns():
    pub = load_published()  # via importlib.resources
    assert set(pub) == {"I", "II", "III", "IV"}
    for tid, table in pub.items():
        assert table.columns == tuple(c.id for c in TABLES[tid].columns)
        for r in table.rows:
            assert r.source.startswith(f"Table {tid}, row '{r.method}'")
    assert pub["III"].rows[5].method == "FeatDepth" and pub["III"].rows[5].values[2] is None  # printed "-"


def test_published_yaml_rejects_unquoted_numbers(tmp_path):
    p = tmp_path / "pub.yaml"
    p.write_text(
        "tables:\n  - {id: I, label: x, title: t, columns: [abs_rel],"
        " rows: [{method: A, data: K, source: s, values: [0.10]}]}\n"
    )
    with pytest.raises(PublishedError, match=r"rows\[0\]\.values: expected numbers as printed"):
        load_published(p)
    p.write_text(
        "tables:\n  - {id: I, label: x, title: t, columns: [abs_rel, rmse],"
        " rows: [{method: A, data: K, source: s, values: ['0.1']}]}\n"
    )
    with pytest.raises(PublishedError, match="1 values for 2 columns"):
        load_published(p)


# ---- the LaTeX parser ---------------------------------------------------------------------------

_MINI = r"""
\begin{table}[t]
  \caption{A \textbf{mini} table}
  \label{tab:mini}
  % \begin{table} commented out: not a table
  \begin{tabular}{|l|c|c|}
    \hline
    \multirow{2}{*}{\textbf{Method}} & \multicolumn{2}{c|}{\cellcolor{green!20}Errors} \\ \cline{2-3}
    & Abs Rel\betterdown & 50\% \\ \hline
    Foo~\cite{foo2020}  & \textbf{0.089}$^{*}$ & \underline{4.90}\footnotemark[1] \\ \hline
    \rowcolor{black!8}
    \textbf{Bar (Ours)}
      & \cellcolor{black!8}\textbf{\underline{0.091}} & - \\
    \specialrule{1pt}{0pt}{0pt}
  \end{tabular}
\end{table}
"""


def test_parser_strips_markup_and_counts_spans():
    (t,) = find_tables(_MINI)
    assert t.label == "tab:mini" and t.caption == "A mini table" and t.n_columns == 3
    cells = [r.cells for r in t.rows]
    assert cells == [
        ("Method", "Errors"),
        ("", "Abs Rel", "50%"),
        ("Foo", "0.089", "4.90"),
        ("Bar (Ours)", "0.091", "-"),
    ]
    assert [r.width for r in t.rows] == [3, 3, 3, 3]
    assert table_by_label(_MINI, "tab:mini") == t
    with pytest.raises(ValueError, match="no table labelled 'tab:nope'"):
        table_by_label(_MINI, "tab:nope")


def test_column_count_of_specs():
    assert column_count("|l|CCC!{\\vrule width 0.6pt}CCC|") == 7
    assert column_count("*{3}{c}p{2cm}") == 4
    assert column_count("@{}lr@{}") == 2
    assert column_count(">{\\centering}X|l") == 2


def test_brace_balance_errors():
    assert brace_balance_errors(r"\begin{a}{x}\end{a}") == []
    assert brace_balance_errors(r"\textbf{x") == ["1 '{' never closed"]
    assert brace_balance_errors(r"\begin{a}\end{b}") != []
    assert brace_balance_errors(r"50\% {a} % } comment") == []


# ---- seeds --------------------------------------------------------------------------------------


def test_aggregate_mean_and_sample_std_by_hand():
    s = aggregate([0.1, 0.2, 0.3])  # deviations -0.1, 0, 0.1: sum of squares 0.02, / (n-1) = 0.01
    assert s.mean == pytest.approx(0.2) and s.std == pytest.approx(0.1) and s.n == 3
    one = aggregate([0.5])
    assert one.mean == 0.5 and one.std is None
    with pytest.raises(ValueError, match="at least one"):
        aggregate([])
    with pytest.raises(ValueError, match="finite"):
        aggregate([0.1, float("nan")])


def test_gap_against_seed_spread():
    a, b = aggregate([0.10, 0.11, 0.12]), aggregate([0.112, 0.118, 0.124])  # std 0.01, 0.006
    v = compare(b, a)
    assert v.gap == pytest.approx(0.008) and v.spread == pytest.approx(0.016) and v.verdict == "within"
    far = compare(aggregate([0.150, 0.152, 0.154]), a)  # gap 0.042 > 0.002 + 0.01
    assert far.verdict == "exceeds" and not far.within
    assert compare(aggregate([0.2]), a).verdict == "unknown"


# ---- mapping -------------------------------------------------------------------------------------


def test_default_mapping_rows_seeds_and_resolutions(tmp_path):
    m = default_mapping(ReportConfig(seeds=(0, 1), extra_resolutions=("1024x320",)))
    t1 = [r for r in m.rows if r.table == "I"]
    assert [r.model for r in t1] == [
        "teacher",
        "manydepth",
        "student",
        "teacher_1024x320",
        "manydepth_1024x320",
        "student_1024x320",
    ]
    assert t1[2].artifacts == ("student@seed0", "student@seed1") and t1[0].artifacts == ("teacher",)
    assert t1[5].resolution == "1024x320" and t1[5].artifacts == ("student_1024x320@seed0", "student_1024x320@seed1")
    t4 = [r for r in m.rows if r.table == "IV"]
    assert len(t4) == 6 and all(r.seeds == (0, 1) for r in t4)
    assert {r.reference for r in t4[:-1]} == {"UM-Depth (full)"} and t4[-1].reference is None
    (tmp_path / "m.yaml").write_text(mapping_to_yaml(m))
    assert load_mapping(tmp_path / "m.yaml") == m  # the YAML form round-trips


def test_mapping_errors_name_the_key(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("rows:\n  - {table: I, label: A, model: a, dataset: d, colour: red}\n")
    with pytest.raises(ConfigError, match=r"rows\[0\]\.colour: unknown key"):
        load_mapping(p)
    p.write_text("rows:\n  - {table: V, label: A, model: a, dataset: d}\n")
    with pytest.raises(ConfigError, match=r"rows\[0\]\.table: expected one of"):
        load_mapping(p)
    p.write_text("rows:\n  - {table: I, label: A, model: a, dataset: d, keys: {nope: x}}\n")
    with pytest.raises(ConfigError, match="keys.nope: not a column of table I"):
        load_mapping(p)
    p.write_text("rows:\n  - {table: IV, label: A, model: a, dataset: d, reference: Full}\n")
    with pytest.raises(ConfigError, match="no row 'Full' in table IV"):
        load_mapping(p)
    with pytest.raises(ConfigError, match="mapping file not found"):
        load_mapping(tmp_path / "absent.yaml")
    with pytest.raises(ConfigError, match="ablation_reference"):
        ReportConfig(ablation_reference="nobody").validate()


def test_normalise_resolution():
    assert normalise_resolution([320, 96]) == "320x96"
    assert normalise_resolution("640×192") == "640x192"
    assert normalise_resolution({"width": 416, "height": 128}) == "416x128"
    assert normalise_resolution("big") is None and normalise_resolution([1.5, 2]) is None


# ---- a synthetic artifacts tree -----------------------------------------------------------------

_DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _metrics(root: Path, model: str, abs_rel: float, seed: int = 0, **extra) -> dict:
    d = {
        "abs_rel": abs_rel,
        "sq_rel": abs_rel * 5,
        "rmse": abs_rel * 40,
        "rmse_log": abs_rel * 1.5,
        "a1": 1 - abs_rel,
        "a2": 1 - abs_rel / 2,
        "a3": 1 - abs_rel / 4,
        "dataset": "synthetic-KITTI",
        "resolution": [40, 12],
        "profile": "embedded",
        "seed": seed,
        "params_hash": f"ph-{model.split('@')[0]}",
        "git_commit": "c0ffee",
        "protocol": "dense",
        "gt_path": "artifacts/prepare_data/gt_depth.npy",
        "regions": {
            r: {"abs_rel": abs_rel + 0.01 * k, "count": 100 * k}
            for k, r in enumerate(("all", "dynamic", "boundary", "static", "textureless"))
        },
        "uncertainty": {"ause_abs_rel": abs_rel / 10, "aurg_abs_rel": abs_rel / 5, "ause_rmse": 0.25, "aurg_rmse": 0.5},
    }
    d.update(extra)
    write_json(root / "artifacts/evaluate" / model / "metrics.json", d)
    return d


def _predictions(root: Path, model: str, disp: np.ndarray, with_images: bool) -> None:
    from umdepth.atomic import save_npz

    arrays = {"disp": disp.astype(np.float32), "names": np.array(["img a", "img b"])}
    if with_images:
        arrays["image_paths"] = np.array(["data/img0.png", "data/img1.png"])
    save_npz(root / "artifacts/evaluate" / model / "predictions.npz", **arrays)


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A partial pipeline: some rows run (with seeds), some missing, one artifact broken."""
    from umdepth.data.images import write_image
    from umdepth.data.kitti_poses import write_kitti_poses

    root = tmp_path_factory.mktemp("repo")
    a = root / "artifacts"
    _metrics(root, "teacher", 0.12345)
    for k, v in enumerate((0.10, 0.11, 0.12)):
        _metrics(root, f"student@seed{k}", v, seed=k)
    for k, v in enumerate((0.112, 0.118, 0.124)):
        _metrics(root, f"ablation_no_flow@seed{k}", v, seed=k)
    for k, v in enumerate((0.150, 0.152, 0.154)):
        _metrics(root, f"ablation_no_prompt@seed{k}", v, seed=k)
    for k, v in enumerate((0.130, 0.134)):  # seed 2 missing
        _metrics(root, f"ablation_uncertainty_no_refine@seed{k}", v, seed=k)
    _metrics(root, "cityscapes_student", 0.2, dataset="synthetic-Cityscapes", resolution="64x32", rmse=None)
    write_text(a / "evaluate/cityscapes_teacher/metrics.json", "{not json")
    write_json(
        a / "evaluate/odometry/odometry.json",
        {
            "09": {"t_err": 4.9012, "r_err": 1.75, "ate": 12.4},
            "10": {"t_err": 7.5, "r_err": 2.333, "ate": 11.925},
            "dataset": "synthetic-KITTI-Odometry",
            "resolution": [40, 12],
            "profile": "embedded",
            "seed": 0,
        },
    )
    # Trajectories of sequence 09: a straight line, the prediction at half scale (7-DoF aligns it).
    t = np.arange(20, dtype=np.float64)
    poses = np.tile(np.eye(4), (20, 1, 1))
    poses[:, 2, 3] = t
    half = poses.copy()
    half[:, 2, 3] *= 0.5
    write_kitti_poses(a / "evaluate/odometry/trajectories/09_gt.txt", poses)
    write_kitti_poses(a / "evaluate/odometry/trajectories/09_pred.txt", half)
    # GT and predictions for the qualitative figure (dense GT, 10 m; one model exact, one 2x off in a corner).
    gt = np.full((2, 12, 40), 10.0, np.float32)
    gt[:, :2] = 0.0  # "sky": no GT
    (a / "prepare_data").mkdir(parents=True)
    np.save(a / "prepare_data/gt_depth.npy", gt)
    rng = np.random.default_rng(0)
    for i in range(2):
        write_image(root / f"data/img{i}.png", (rng.random((12, 40, 3)) * 255).astype(np.uint8))
    exact = np.full((2, 12, 40), 0.1)
    off = exact.copy()
    off[:, 8:, 30:] = 0.05
    _predictions(root, "teacher", exact, with_images=True)
    _predictions(root, "student@seed0", off, with_images=False)
    # Training curves: one stage with a per-step log, one with only the loop's final metrics.
    lines = [
        json.dumps({"step": s, "loss/total": 1.0 / s, "loss/photometric": 0.5 / s, "lr": 1e-4}) for s in range(1, 11)
    ]
    write_text(a / "train_teacher/train_log.jsonl", "\n".join(lines) + "\n")
    write_json(
        a / "train_student/metrics.json",
        {"stage": "train_student", "step": 300, "val": {}, "train": {"loss/total": 0.2, "loss/triplet": 0.05}},
    )
    cfg = ReportConfig(seeds=(0, 1, 2), seeded_models=("student",), qualitative_images=(0, 1))
    mapping = default_mapping(cfg)
    result = build_report(mapping, a, root / "reports")
    return root, mapping, result


def _md_row(md: str, table_title: str, label: str, kind: str = "measured") -> list[str]:
    section = md.split(f"## {table_title}", 1)[1].split("\n## ", 1)[0]
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        if cells and cells[0] == label and cells[-1].startswith(kind):
            return cells
    raise AssertionError(f"no {kind} row {label!r} in {table_title}")


def test_measured_cells_are_the_artifact_numbers_at_three_decimals(tree):
    root, _, _ = tree
    md = (root / "reports/tables.md").read_text()
    teacher = _md_row(md, TABLES["I"].title, "Monodepth2-like (teacher)")
    v = 0.12345
    assert teacher[4:11] == [f"{x:.3f}" for x in (v, v * 5, v * 40, v * 1.5, 1 - v, 1 - v / 2, 1 - v / 4)]
    assert teacher[2] == "synthetic-KITTI" and teacher[3] == "40×12"  # the dataset named on the row
    assert teacher[-1] == "measured: evaluate/teacher/metrics.json"
    odo = _md_row(md, TABLES["III"].title, "UM-Depth (ours)")
    assert odo[2] == "synthetic-KITTI-Odometry" and odo[4:10] == [
        "4.90",
        "1.75",
        "12.40",
        "7.50",
        "2.33",
        "11.93",
    ]  # 2 decimals as Table III
    rows = list(csv.DictReader(io.StringIO((root / "reports/tables.csv").read_text())))
    cell = next(
        r for r in rows if r["table"] == "I" and r["row"] == "Monodepth2-like (teacher)" and r["column"] == "rmse"
    )
    assert (
        float(cell["value"]) == v * 40 and cell["display"] == "4.938" and cell["status"] == "ok"
    )  # full precision in the CSV


def test_published_rows_carry_their_source(tree):
    root, _, _ = tree
    md = (root / "reports/tables.md").read_text()
    ranjan = _md_row(md, TABLES["I"].title, "Ranjan", "published")
    assert (
        ranjan[4] == "0.148"
        and ranjan[-1] == "published: Table I, row 'Ranjan' (832x256)"
        and ranjan[2] == "KITTI Eigen"
    )
    ours = _md_row(md, TABLES["III"].title, "UM-Depth (paper)", "published")
    assert (
        ours[4:10] == ["4.90", "1.75", "12.47", "7.49", "2.33", "11.93"]
        and ours[-1] == "published: Table III, row 'UM-Depth (Ours)'"
    )
    feat = _md_row(md, TABLES["III"].title, "FeatDepth", "published")
    assert feat[6] == "-"  # the paper prints "-"
    tex = (root / "reports/tables.tex").read_text()
    assert "published: Table I, row 'Ours' (640x192)" in tex


def test_seed_rows_show_mean_std_and_the_spread_marker(tree):
    root, _, _ = tree
    md = (root / "reports/tables.md").read_text()
    t4 = TABLES["IV"].title
    assert _md_row(md, t4, "UM-Depth (full)")[4] == "0.110 ± 0.010"
    assert _md_row(md, t4, "w/o Optical Flow")[4] == "0.118 ± 0.006†"  # gap 0.008 <= 0.010 + 0.006
    assert _md_row(md, t4, "w/o Prompt")[4] == "0.152 ± 0.002"  # gap 0.042 exceeds the spread: no mark
    partial = _md_row(md, t4, "w/ Uncertainty (no refine)")[4]
    assert partial.startswith("0.132 ± 0.003 (n=2/3)")  # std of (0.130, 0.134) = 0.00283
    assert "within the seed spread" in md.split(f"## {t4}")[1].split("\n## ")[0]
    rows = list(csv.DictReader(io.StringIO((root / "reports/tables.csv").read_text())))
    nf = next(
        r
        for r in rows
        if r["table"] == "IV"
        and r["row"] == "w/o Optical Flow"
        and r["column"] == "abs_rel"
        and r["kind"] == "measured"
    )
    assert (
        nf["within_seed_spread"] == "within"
        and float(nf["gap_to_reference"]) == pytest.approx(0.008)
        and float(nf["seed_spread"]) == pytest.approx(0.016)
    )
    assert nf["n_seeds"] == "3" and float(nf["std"]) == pytest.approx(0.006)


def test_missing_and_broken_artifacts_are_visible_not_fatal(tree):
    root, _, result = tree
    md = (root / "reports/tables.md").read_text()
    resnet = _md_row(md, TABLES["IV"].title, "w/ ResNet34 Encoder")
    assert resnet[4:8] == ["not run"] * 4
    assert any("ablation_resnet34@seed0/metrics.json" in w and "not run" in w for w in result.warnings)
    assert any("ablation_uncertainty_no_refine" in w and "1 of 3 seed artifacts missing" in w for w in result.warnings)
    assert _md_row(md, TABLES["II"].title, "Monodepth2-like (teacher)")[4] == "unreadable"
    assert any("cityscapes_teacher/metrics.json: not valid JSON" in w for w in result.warnings)
    city = _md_row(md, TABLES["II"].title, "UM-Depth (ours)")
    assert city[2] == "synthetic-Cityscapes" and city[3] == "64×32" and city[6] == "NaN"  # rmse null in the artifact
    assert not any(
        "UM-Depth (ours)" in w and "dataset" in w for w in result.warnings if w.startswith("Table II")
    )  # declared == artifact
    assert "## Warnings" in md and "not run" in md.split("## Warnings")[1]
    assert result.not_run > 0


def test_regions_and_uncertainty_tables(tree):
    root, _, _ = tree
    md = (root / "reports/tables.md").read_text()
    reg = _md_row(md, TABLES["regions"].title, "UM-Depth (ours)")
    assert reg[4:9] == ["0.110 ± 0.010", "0.120 ± 0.010", "0.130 ± 0.010", "0.140 ± 0.010", "0.150 ± 0.010"]
    unc = _md_row(md, TABLES["uncertainty"].title, "UM-Depth (ours)")
    assert unc[4] == "0.0110 ± 0.0010"  # 4 decimals for the calibration table


def test_uncertainty_keys_flat_as_the_evaluate_cli_writes_them(tmp_path):
    write_json(tmp_path / "evaluate/m/metrics.json", {"ause_abs_rel": 0.0123, "dataset": "d", "resolution": [4, 2]})
    warnings: list[str] = []
    rows = (MeasuredRow("uncertainty", "M", "m", "d"),)
    (t,) = resolve_tables(ReportMapping(rows), ArtifactStore(tmp_path), {}, warnings)
    assert t.rows[0].cells[0].text(4) == "0.0123" and t.rows[0].cells[1].status == "no key"
    assert any("no key 'aurg_abs_rel'" in w for w in warnings)


def test_latex_is_structurally_sound(tree):
    root, _, result = tree
    tex = (root / "reports/tables.tex").read_text()
    assert brace_balance_errors(tex) == []
    tables = [t for t in find_tables(tex) if t.label != "tab:umdepth_claims"]  # the claims: tests/test_report_claims.py
    assert len(tables) == len(result.tables)
    for t, resolved in zip(tables, result.tables):
        assert t.label == f"tab:umdepth_{resolved.spec.id}"
        assert len(t.rows) == 1 + len(resolved.rows)  # header + every row
        assert all(r.width == t.n_columns for r in t.rows), t.label
    # The published cells read back from our LaTeX equal the paper's (via the same parser).
    t1 = next(t for t in tables if t.label == "tab:umdepth_I")
    assert t1.rows[1].cells[:5] == ("Ranjan", "F", "KITTI Eigen", "832×256", "0.148")


def test_readme_describes_the_run(tree):
    root, _, result = tree
    readme = (root / "reports/README.md").read_text()
    assert "`embedded`" in readme and "`c0ffee`" in readme and "`ph-student`" in readme
    assert (
        "| I | UM-Depth (ours) | synthetic-KITTI | 40×12 | student@seed0, student@seed1, student@seed2 (3/3) |"
        in readme
    )
    assert "| IV | w/ ResNet34 Encoder | synthetic-KITTI | ? | not run (0/3) |" in readme
    assert f"## Warnings ({len(result.warnings)})" in readme
    assert "`artifacts/evaluate/teacher/metrics.json`" in readme  # the artifacts read, with their hash
    assert load_mapping(root / "reports/mapping.yaml") == tree[1]


def test_figures_are_written_non_empty_pngs(tree):
    root, _, result = tree
    figs = root / "reports/figures"
    names = sorted(p.name for p in figs.glob("*.png"))
    assert {
        "qualitative_kitti.png",
        "qualitative_ablation.png",
        "training_curves.png",
        "bars_I.png",
        "bars_IV.png",
        "trajectories.png",
    } <= set(names)
    assert "qualitative_cityscapes.png" not in names  # no predictions at all: not drawn, warned
    assert any("qualitative_cityscapes: not drawn" in w for w in result.warnings)
    for p in figs.glob("*.png"):
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 2000
    assert any("train_student" in w and "final step only" in w for w in result.warnings)


def test_figures_are_deterministic_and_stale_ones_removed(tree, tmp_path):
    root, mapping, _ = tree
    small = ReportMapping(
        tuple(r for r in mapping.rows if r.table == "IV"),
        FigureSpec(qualitative=(mapping.figures.qualitative[0],), curve_stages=("train_teacher",)),
    )
    out = tmp_path / "r"
    (out / "figures").mkdir(parents=True)
    (out / "figures/old_figure.png").write_bytes(PNG_MAGIC)
    build_report(small, root / "artifacts", out)
    first = {p.name: p.read_bytes() for p in (out / "figures").glob("*.png")}
    first_md = (out / "tables.md").read_text()
    assert "old_figure.png" not in first and "qualitative_kitti.png" in first
    build_report(small, root / "artifacts", out)
    assert {p.name: p.read_bytes() for p in (out / "figures").glob("*.png")} == first
    assert (out / "tables.md").read_text() == first_md


def test_a_killed_builds_temporaries_are_removed_by_the_next_build(tree, tmp_path):
    import subprocess
    import sys

    root, mapping, _ = tree
    out = tmp_path / "r"
    code = (
        "import os, signal, sys\nfrom umdepth.atomic import atomic_open\n"
        "with atomic_open(sys.argv[1], 'wb') as fh:\n    fh.write(b'half')\n    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    for target in (out / "figures/training_curves.png", out / "tables.md", out / "plots/rows.json"):
        assert subprocess.run([sys.executable, "-c", code, str(target)], check=False).returncode == -9
    assert len(list(out.rglob("*.tmp"))) == 3
    small = ReportMapping(
        tuple(r for r in mapping.rows if r.table == "IV"), FigureSpec(curve_stages=("train_teacher",))
    )
    result = build_report(small, root / "artifacts", out)
    assert list(out.rglob("*.tmp")) == []
    assert not any(".tmp" in str(f) for f in result.files) and ".tmp" not in (out / "README.md").read_text()


def _seeded_student_log(root: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the tree's artifacts whose student logs under its first seed's folder, as the pipeline writes it."""
    import shutil

    a = tmp_path / "artifacts"
    shutil.copytree(root / "artifacts", a)
    shutil.rmtree(a / "train_student")
    lines = [json.dumps({"step": s, "loss/total": 2.0 / s, "loss/triplet": 0.2 / s}) for s in range(1, 6)]
    write_text(a / "train_student/seed0/train_log.jsonl", "\n".join(lines) + "\n")
    params = tmp_path / "params.yaml"
    params.write_text("tracking: {enabled: false}\nreport: {seeds: [0, 1, 2], qualitative_images: [0, 1]}\n")
    return a, params


def test_cli_build_takes_the_report_stages_mapping(tree, tmp_path):
    from umdepth.config import Params, load_params
    from umdepth.reporting.build import report_mapping
    from umdepth.reporting.cli import resolve_mapping

    a, params = _seeded_student_log(tree[0], tmp_path)
    mapping, _ = resolve_mapping(None, str(params), (), str(a))
    assert mapping == report_mapping(load_params(params).report, a)
    assert mapping.figures.curve_stages == ("train_teacher", "train_student/seed0")  # the student's curves are drawn
    absent, _ = resolve_mapping(None, str(tmp_path / "absent.yaml"), (), str(a))
    assert absent == report_mapping(Params().report, a) and all(r.seeds == (0,) for r in absent.rows if r.table == "IV")


@pytest.mark.slow
def test_cli_build_and_the_report_stage_write_the_same_report(tree, tmp_path):
    from umdepth.cli import main
    from umdepth.config import load_params
    from umdepth.stages.report import run_report

    a, params = _seeded_student_log(tree[0], tmp_path)
    assert (
        main(["report", "build", "--artifacts", str(a), "--out", str(tmp_path / "cli"), "--params", str(params)]) == 0
    )
    stage = run_report(load_params(params), artifacts=a, out=tmp_path / "stage")
    assert not any("train_student" in w for w in stage.warnings)
    names = sorted(p.relative_to(tmp_path / "stage") for p in (tmp_path / "stage").rglob("*") if p.is_file())
    assert Path("plots/rows.json") in names and Path("figures/training_curves.png") in names
    assert sorted(p.relative_to(tmp_path / "cli") for p in (tmp_path / "cli").rglob("*") if p.is_file()) == names
    for name in names:
        assert (tmp_path / "cli" / name).read_bytes() == (tmp_path / "stage" / name).read_bytes(), name


def test_error_map_closed_form():
    gt = np.full((4, 8), 10.0, np.float32)
    gt[0] = 0.0  # no GT on the first row
    depth = np.full((4, 8), 10.0, np.float32)
    depth[3, :4] = 20.0  # 4 of 24 valid pixels 2x too far; the median stays 10: ratio 1
    err = error_map(gt, 1.0 / depth, "dense")
    assert np.isnan(err[0]).all()
    assert np.allclose(err[3, :4], 1.0) and np.allclose(err[1:3], 0.0) and np.allclose(err[3, 4:], 0.0)


def test_read_training_log(tmp_path):
    write_text(
        tmp_path / "train_log.jsonl",
        '{"step": 2, "loss/total": 0.5}\nnot json\n{"step": 1, "loss/total": 1.0, "lr": 1e-4}\n',
    )
    curves, origin = read_training_log(tmp_path)
    assert curves == {"loss/total": [(1, 1.0), (2, 0.5)]} and origin.endswith("train_log.jsonl")
    (tmp_path / "train_log.jsonl").unlink()
    write_json(tmp_path / "metrics.json", {"stage": "s", "step": 7, "val": {}, "train": {"loss/total": 0.3}})
    curves, origin = read_training_log(tmp_path)
    assert curves == {"loss/total": [(7, 0.3)]} and "final step only" in origin
    assert read_training_log(tmp_path / "nothing")[0] == {}


def test_artifact_lookup_statuses(tmp_path):
    write_json(tmp_path / "evaluate/m/metrics.json", {"a": 1.5, "b": None, "c": "x", "n": {"09": {"t": 2}}})
    s = ArtifactStore(tmp_path)
    assert s.lookup("m", "metrics.json", "a").value == 1.5
    assert s.lookup("m", "metrics.json", "n.09.t").value == 2.0
    assert s.lookup("m", "metrics.json", "b").status == "NaN"
    assert s.lookup("m", "metrics.json", "c").status == "unreadable"
    assert s.lookup("m", "metrics.json", "zz").status == "no key"
    assert s.lookup("other", "metrics.json", "a").status == "not run"


def test_dataset_disagreement_is_warned_and_the_artifact_shown(tmp_path):
    _metrics(tmp_path, "teacher", 0.1, dataset="KITTI Eigen", resolution=[640, 192])
    rows = (MeasuredRow("I", "T", "teacher", "synthetic-KITTI", resolution="320x96"),)
    warnings: list[str] = []
    (t,) = [
        x
        for x in resolve_tables(ReportMapping(rows), ArtifactStore(tmp_path / "artifacts"), {}, warnings)
        if x.spec.id == "I"
    ]
    assert t.rows[0].dataset == "KITTI Eigen" and t.rows[0].resolution == "640x192"
    assert any("differs from the declared 'synthetic-KITTI'" in w for w in warnings)
    assert any("resolution 640x192 differs from the declared 320x96" in w for w in warnings)


# ---- CLI ---------------------------------------------------------------------------------------


def test_cli_build_strict_published_and_check(tree, tmp_path, capsys):
    from umdepth.cli import main

    root, _, _ = tree
    args = [
        "report",
        "build",
        "--artifacts",
        str(root / "artifacts"),
        "--out",
        str(tmp_path / "out"),
        "--params",
        str(tmp_path / "absent.yaml"),
    ]
    mapping_file = tmp_path / "m.yaml"
    mapping_file.write_text("rows:\n  - {table: I, label: T, model: teacher, dataset: synthetic-KITTI}\n")
    assert main(args + ["--mapping", str(mapping_file)]) == 0
    assert (tmp_path / "out/tables.md").is_file() and "not run" not in (tmp_path / "out/tables.md").read_text().split(
        "## Warnings"
    )[0]
    assert main(args + ["--strict"]) == 1  # the default mapping: rows not run
    params = tmp_path / "params.yaml"
    params.write_text("report:\n  seeds: [0, 1, 2]\n  colour: red\n")
    assert main(["report", "mapping", "--params", str(params)]) == 2
    assert "report.colour: unknown key" in capsys.readouterr().err
    capsys.readouterr()
    assert main(["report", "published", "--table", "III"]) == 0
    out = capsys.readouterr().out
    assert "UM-Depth (paper)" in out and "4.90" in out and "Table I —" not in out
    if PAPER.is_file():
        assert main(["report", "check-paper", "--tex", str(PAPER)]) == 0
    assert main(["report", "check-paper", "--tex", str(tmp_path / "none.tex")]) == 2


def test_qualitative_spec_labels_must_match_models():
    with pytest.raises(ConfigError, match="labels"):
        QualitativeSpec("x", ("a", "b"), ("only one",)).validate()


def test_parse_rows_keeps_escaped_ampersand():
    (row,) = parse_tabular_rows(r"A \& B & 1 \\")
    assert row.cells == ("A & B", "1")


# ---- metrics.json: the headline numbers --------------------------------------------------------


def _headline(v: float) -> dict[str, float]:
    """The headline depth numbers of a `_metrics` artifact with abs_rel ``v``."""
    return {"abs_rel": v, "sq_rel": v * 5, "rmse": v * 40, "rmse_log": v * 1.5, "a1": 1 - v}


def _leaves(node):
    if isinstance(node, dict):
        for v in node.values():
            yield from _leaves(v)
    else:
        yield node


def test_headline_metrics_json_layout_and_numbers(tree):
    root, _, result = tree
    path = root / "reports/metrics.json"
    assert path in result.files
    m = json.loads(path.read_text())
    assert set(m) == {"kitti", "cityscapes", "odometry", "ablations"}
    assert all(type(x) is float for x in _leaves(m))  # every leaf a number: one DVC metric column each
    # Table I: manydepth not run -> left out; the teacher ran once -> its mean only
    assert set(m["kitti"]) == {"teacher", "student"}
    assert m["kitti"]["teacher"] == {"mean": _headline(0.12345)}
    student = m["kitti"]["student"]
    assert set(student) == {"mean", "seed0", "seed1", "seed2"}
    for k, v in enumerate((0.10, 0.11, 0.12)):
        assert student[f"seed{k}"] == _headline(v)  # each seed's own numbers, as its artifact holds them
    assert student["mean"] == pytest.approx(_headline(0.11), abs=1e-12)
    # Table II: the teacher's artifact is broken and manydepth missing (left out); rmse null (left out)
    city = _headline(0.2)
    del city["rmse"]
    assert m["cityscapes"] == {"cityscapes_student": {"mean": city}}
    # Table III: the odometry artifact's names, per sequence
    assert m["odometry"] == {
        "odometry": {
            "mean": {
                "09": {"t_err": 4.9012, "r_err": 1.75, "ate": 12.4},
                "10": {"t_err": 7.5, "r_err": 2.333, "ate": 11.925},
            }
        }
    }
    # Table IV: a1 too (read from the artifact though the table has no a1 column); seed 2 of one row missing
    abl = m["ablations"]
    assert set(abl) == {"student", "ablation_no_flow", "ablation_no_prompt", "ablation_uncertainty_no_refine"}
    assert abl["student"] == student
    partial = abl["ablation_uncertainty_no_refine"]
    assert set(partial) == {"mean", "seed0", "seed1"} and partial["seed1"] == _headline(0.134)
    assert partial["mean"] == pytest.approx(_headline(0.132), abs=1e-12)
    assert abl["ablation_no_prompt"]["mean"] == pytest.approx(_headline(0.152), abs=1e-12)


def test_headline_rows_with_one_seed_have_only_the_mean(tmp_path):
    from umdepth.reporting.headline import headline_metrics

    _metrics(tmp_path, "student@seed0", 0.2)
    _metrics(tmp_path, "ablation_no_flow@seed0", 0.3, a1=None)  # a null number is left out, not written
    mapping = default_mapping(ReportConfig(seeds=(0,)))
    no_a1 = _headline(0.3)
    del no_a1["a1"]
    assert headline_metrics(mapping, ArtifactStore(tmp_path / "artifacts")) == {
        "kitti": {"student": {"mean": _headline(0.2)}},
        "cityscapes": {},
        "odometry": {},
        "ablations": {"student": {"mean": _headline(0.2)}, "ablation_no_flow": {"mean": no_a1}},
    }


def test_region_table_note_says_which_truth_it_uses(tree):
    root, _, result = tree
    (regions,) = [t for t in result.tables if t.spec.id == "regions"]
    note = regions.notes[0]
    assert "dense truth" in note and "sparse LiDAR GT" in note and "rank the models differently" in note
    md = (root / "reports/tables.md").read_text()
    assert f"- {note}" in md.split(f"## {TABLES['regions'].title}", 1)[1].split("\n## ", 1)[0]


def test_an_input_read_by_absolute_path_is_listed_relative_to_the_repository(tmp_path, monkeypatch):
    gt = tmp_path / "artifacts" / "prepare_kitti_raw" / "gt_depths.npz"
    gt.parent.mkdir(parents=True)
    gt.write_bytes(b"gt")
    outside = tmp_path.parent / f"{tmp_path.name}-outside.npz"
    outside.write_bytes(b"x")
    monkeypatch.chdir(tmp_path)
    store = ArtifactStore("artifacts")  # relative, as the report stage builds it
    store.record(gt)  # absolute, as a manifest's resolved paths are
    store.record(outside)
    assert set(store.digests) == {"artifacts/prepare_kitti_raw/gt_depths.npz", str(outside)}
