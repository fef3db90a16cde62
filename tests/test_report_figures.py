"""Report additions: best-per-column bold in comparable blocks (tables.tex, booktabs, structure), the
motion-mask table, the uncertainty-map and motion-mask figures and their README captions, and the
evaluate stage's mask functions (M_flow of eqs. (10)-(12) as training builds it, agreement, resizing), the
bar whiskers, the qualitative figure's layout and images, the uncertainty figure's one sigma^2 scale and the
motion table's zeros and empty sets.

The LaTeX is checked structurally here (braces, environments, math delimiters, booktabs rules, ASCII only,
the bold cells); tests/test_report_latex.py compiles it with pdflatex."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
import torch

from tests.test_reporting import PNG_MAGIC, _metrics
from umdepth.atomic import save_npz, write_json
from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.build import build_report
from umdepth.reporting.map_figures import image_iou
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
from umdepth.reporting.paper_tex import brace_balance_errors, find_tables, strip_comments
from umdepth.reporting.published import PublishedRow, PublishedTable
from umdepth.reporting.resolve import PAPER_ROW, resolve_tables
from umdepth.reporting.tables import best_cells, latex_escape, render_latex, render_markdown
from umdepth.stages.evaluate import mask_agreement, motion_maps, resize_mask

# ---- best per column, within comparable blocks ------------------------------------------------------

_COLS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _pub_row(method: str, abs_rel: str, a1: str, display: str | None = None, res: str = "640x192") -> PublishedRow:
    return PublishedRow(
        method=method,
        train="",
        data="KITTI Eigen",
        resolution=res,
        values=(abs_rel, "1.0", "4.0", "0.2", a1, "0.9", "0.98"),
        source=f"Table I, row '{method}'",
        display=display,
    )


def _published_I() -> dict[str, PublishedTable]:
    rows = (
        _pub_row("A", "0.120", "0.880"),
        _pub_row("B", "0.100", "0.890"),  # best abs_rel of group 1 (ties with Ours)
        _pub_row("Ours", "0.100", "0.900", display=PAPER_ROW),  # closes group 1
        _pub_row("C", "0.090", "0.910", res="1024x320"),  # group 2: better than anything in group 1
        _pub_row("Ours", "0.095", "0.905", display=PAPER_ROW, res="1024x320"),
    )
    return {"I": PublishedTable(id="I", label="tab:x", title="t", columns=_COLS, rows=rows)}


@pytest.fixture
def bold_tree(tmp_path):
    """Measured Table I rows on two datasets, with a tie at 3 decimals and a lone KITTI-like row."""
    root = tmp_path / "repo"
    _metrics(root, "teacher", 0.2004)
    _metrics(root, "manydepth", 0.2001)  # ties the teacher at 0.200 (displayed): both bold
    _metrics(root, "student", 0.3)
    _metrics(root, "real_student", 0.01, dataset="KITTI Eigen", resolution=[640, 192])  # alone in its block: no bold
    rows = tuple(
        MeasuredRow("I", label, model, "synthetic-KITTI")
        for label, model in (("T", "teacher"), ("M", "manydepth"), ("S", "student"), ("R", "real_student"))
    )
    warnings: list[str] = []
    (t1,) = resolve_tables(ReportMapping(rows), ArtifactStore(root / "artifacts"), _published_I(), warnings)
    return t1


def test_best_cells_per_block_with_ties_and_direction(bold_tree):
    t = bold_tree
    labels = [r.label for r in t.rows]
    assert labels == ["A", "B", PAPER_ROW, "C", PAPER_ROW, "T", "M", "S", "R"]
    assert [r.block for r in t.rows] == ["published:0"] * 3 + ["published:1"] * 2 + [
        "measured:synthetic-KITTI@40x12"
    ] * 3 + ["measured:KITTI Eigen@640x192"]
    best = best_cells(t)
    col = {c.id: k for k, c in enumerate(t.spec.columns)}

    def bold_rows(cid: str) -> list[int]:
        return sorted(i for i, k in best if k == col[cid])

    # abs_rel (lower): group 1 tie B / Ours; group 2 C (not compared with group 1); measured tie T / M; R alone
    assert bold_rows("abs_rel") == [1, 2, 3, 5, 6]
    # a1 (higher): Ours in group 1, C in group 2; measured: 1 - abs_rel, so T and M tie again at 0.800
    assert bold_rows("a1") == [2, 3, 5, 6]
    # sq_rel printed "1.0" in every published row: all tie -> all bold;
    # measured 5 * abs_rel: M (1.000 < T's 1.002) alone
    assert bold_rows("sq_rel") == [0, 1, 2, 3, 4, 6]


def test_unranked_columns_and_lone_rows_are_never_bold(tmp_path):
    write_json(
        tmp_path / "evaluate/a/metrics.json",
        {
            "motion_mask": {"iou": 0.5, "precision": 0.6, "recall": 0.7, "pred_fraction": 0.1, "truth_fraction": 0.02},
            "dataset": "d",
            "resolution": [4, 2],
        },
    )
    write_json(
        tmp_path / "evaluate/b/metrics.json",
        {
            "motion_mask": {"iou": 0.4, "precision": 0.9, "recall": 0.7, "pred_fraction": 0.3, "truth_fraction": 0.02},
            "dataset": "d",
            "resolution": [4, 2],
        },
    )
    rows = (MeasuredRow("motion", "A", "a", "d"), MeasuredRow("motion", "B", "b", "d"))
    (t,) = resolve_tables(ReportMapping(rows), ArtifactStore(tmp_path), {}, [])
    assert t.spec.id == "motion"
    assert t.rows[0].cells[0].stats.mean == 0.5 and t.rows[1].cells[1].stats.mean == 0.9  # the artifact's numbers
    assert best_cells(t) == {(0, 0), (1, 1), (0, 2), (1, 2)}  # iou A, precision B, recall tie; fractions never
    (lone,) = resolve_tables(ReportMapping(rows[:1]), ArtifactStore(tmp_path), {}, [])
    assert best_cells(lone) == set()


# ---- LaTeX structure (compiled by tests/test_report_latex.py) ----------------------------------------


def _math_delimiters_balanced(tex: str) -> list[int]:
    """Line numbers with an odd number of unescaped ``$`` (an unclosed inline formula)."""
    return [n for n, line in enumerate(strip_comments(tex).splitlines(), 1) if len(re.findall(r"(?<!\\)\$", line)) % 2]


# A column spec with one level of nested braces: >{\raggedright\arraybackslash}p{3.4cm}
_SPEC = r"\{((?:[^{}]|\{[^{}]*\})*)\}"


def _tabular_specs(tex: str) -> list[str]:
    return re.findall(r"\\begin\{tabular\}" + _SPEC, tex)


def _tabular_bodies(tex: str) -> list[str]:
    return [m[1] for m in re.findall(r"\\begin\{tabular\}" + _SPEC + r"(.*?)\\end\{tabular\}", tex, flags=re.S)]


def test_latex_structure_booktabs_and_bold(bold_tree):
    t = bold_tree
    tex = render_latex([t], ["a warning with & and %\nand a second line"])
    assert brace_balance_errors(tex) == []
    assert _math_delimiters_balanced(tex) == []
    assert tex.isascii()
    assert r"\hline" not in tex and "|" not in _tabular_specs(tex)[0]
    (body,) = _tabular_bodies(tex)
    rules = re.findall(r"\\(toprule|midrule|bottomrule)", body)
    # top, after the header, between the 4 blocks (3), bottom
    assert rules == ["toprule", "midrule", "midrule", "midrule", "midrule", "bottomrule"]
    assert body.strip().startswith(r"\toprule") and body.strip().endswith(r"\bottomrule")
    assert all(line.startswith("%") for line in tex.splitlines() if "warning with" in line or "second line" in line)
    (parsed,) = find_tables(tex)
    assert len(parsed.rows) == 1 + len(t.rows) and all(r.width == parsed.n_columns for r in parsed.rows)
    # \textbf exactly in the cells best_cells names: one per (column, block), more only for ties
    lines = [ln for ln in body.splitlines() if ln.rstrip().endswith(r"\\")][1:]  # data rows (header dropped)
    assert len(lines) == len(t.rows)
    found = set()
    for i, ln in enumerate(lines):
        cells = re.split(r"(?<!\\)&", ln.rstrip()[:-2])
        for k in range(len(t.spec.columns)):
            if cells[4 + k].strip().startswith(r"\textbf{"):
                found.add((i, k))
        assert not any(r"\textbf" in c for c in cells[:4] + cells[4 + len(t.spec.columns) :])
    assert found == best_cells(t)
    assert lines[1].split("&")[4].strip() == r"\textbf{0.100}"  # printed value kept, as printed


def test_latex_escape_specials_and_unicode():
    assert latex_escape("a_b & c% #1 {x} $y ~ ^") == r"a\_b \& c\% \#1 \{x\} \$y \textasciitilde{} \textasciicircum{}"
    assert latex_escape("back\\slash") == r"back\textbackslash{}slash"
    assert latex_escape("δ<1.25²") == r"$\delta<$1.25$^{2}$"  # adjacent math pieces merge (no "$$")
    assert latex_escape("|Δ| ≥ σ·τ → ‖") == r"$|\Delta|$ $\ge$ $\sigma\cdot\tau$ $\to$ $\|$"
    assert latex_escape("café ✓") == "cafe ?"  # unknown characters never reach pdflatex
    for s in ("|Δ| ≥ σ", "δ<1.25²", "±†"):
        assert _math_delimiters_balanced(latex_escape(s)) == []


def test_report_tables_tex_is_structurally_sound(fig_tree):
    root, result = fig_tree
    tex = (root / "reports/tables.tex").read_text()
    assert brace_balance_errors(tex) == [] and _math_delimiters_balanced(tex) == [] and tex.isascii()
    assert r"\usepackage{booktabs}" in tex  # said in the header comment: the one package needed
    found = [t for t in find_tables(tex) if t.label != "tab:umdepth_claims"]  # the claims: tests/test_report_claims.py
    bodies = _tabular_bodies(tex)[: len(found)]  # the claims table comes last
    assert len(bodies) == len(result.tables) == len(found)
    for body, t in zip(bodies, result.tables):
        assert body.count(r"\toprule") == 1 and body.count(r"\bottomrule") == 1
        assert body.count(r"\midrule") == 1 + len({r.block for r in t.rows}) - 1
        assert body.count(r"\textbf{") == len(best_cells(t))
    motion = next(t for t in result.tables if t.spec.id == "motion")
    assert [r.label for r in motion.rows] == ["UM-Depth (ours)"]


# ---- evaluate-side functions ---------------------------------------------------------------------


def test_mask_agreement_closed_form():
    pred = np.zeros((1, 2, 4), bool)
    truth = np.zeros((1, 2, 4), bool)
    pred[0, 0, :3] = True  # 3 marked
    truth[0, 0, 1:] = True  # 3 true: overlap 2
    valid = np.ones_like(pred)
    valid[0, 1, 3] = False
    a = mask_agreement(pred, truth, valid)
    assert (a["tp"], a["fp"], a["fn"], a["pixels"]) == (2, 1, 1, 7)
    assert (
        a["iou"] == pytest.approx(2 / 4)
        and a["precision"] == pytest.approx(2 / 3)
        and a["recall"] == pytest.approx(2 / 3)
    )
    assert a["pred_fraction"] == pytest.approx(3 / 7) and a["truth_fraction"] == pytest.approx(3 / 7)
    valid[0, 0, 1:3] = False  # the overlap is outside the valid pixels
    assert mask_agreement(pred, truth, valid)["tp"] == 0
    empty = mask_agreement(np.zeros((1, 2, 2), bool), np.zeros((1, 2, 2), bool))
    assert np.isnan(empty["iou"]) and np.isnan(empty["precision"]) and empty["pred_fraction"] == 0.0
    assert image_iou(pred[0], truth[0], np.ones((2, 4), bool)) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="one shape"):
        mask_agreement(pred, truth[:, :1])


def test_resize_mask_area_majority():
    m = np.zeros((1, 4, 8), bool)
    m[0, :2, :2] = True  # one 2x2 block -> exactly one pixel at half size
    m[0, 2, 4:6] = True  # a 1-row strip: a quarter... half of each 2x2 cell -> kept (>= 0.5)
    out = resize_mask(m, 2, 4)
    assert out.dtype == bool and out.shape == (1, 2, 4)
    assert out[0].tolist() == [[True, False, False, False], [False, False, True, False]]
    assert resize_mask(m, 4, 8).tolist() == m.tolist()
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        resize_mask(m[0], 2, 4)


class _Depth:
    def __init__(self, depth):
        self.depth = depth


class _Pose:
    """A pose net whose matrix is the identity (no camera motion): the rigid flow is zero."""

    def __call__(self, earlier, later):
        b = earlier.shape[0]
        return type("P", (), {"matrix": staticmethod(lambda invert=False: torch.eye(4).expand(b, 4, 4).clone())})()


class _System:
    def __init__(self, h, w):
        self.pose = _Pose()
        self.h, self.w = h, w

    def teacher(self, target):
        return {0: _Depth(torch.full((target.shape[0], 1, self.h, self.w), 10.0))}


def _batch(b, h, w, valid=True):
    K = torch.eye(4).expand(b, 4, 4).clone()
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = 10.0, 10.0, w / 2, h / 2
    return {
        ("color", 0, 0): torch.zeros(b, 3, h, w),
        ("color", -1, 0): torch.zeros(b, 3, h, w),
        ("K", 0): K,
        ("inv_K", 0): torch.linalg.inv(K),
        ("valid", -1): torch.tensor([valid] * b),
    }


def test_motion_maps_marks_the_moving_patch():
    """Static camera (rigid flow 0); optical flow 5 px on a 2x2 patch: tau = the mean residual, only the patch
    moves (eq. (12))."""
    h, w = 6, 8
    flow = torch.zeros(1, 2, h, w)
    flow[0, 0, 2:4, 3:5] = 5.0
    maps = motion_maps(_System(h, w), _batch(1, h, w), flow)
    assert maps["valid"].all()
    assert maps["tau"].item() == pytest.approx(5.0 * 4 / (h * w))
    expected = torch.zeros(1, 1, h, w, dtype=torch.bool)
    expected[0, 0, 2:4, 3:5] = True
    assert torch.equal(maps["mask"], expected)
    assert torch.allclose(maps["residual"][0, 0, 2:4, 3:5], torch.full((2, 2), 5.0))
    # the floor of eq. (12)'s threshold (motion_min_threshold) above the patch's residual: nothing moves
    floored = motion_maps(_System(h, w), _batch(1, h, w), flow, min_threshold=6.0)
    assert not floored["mask"].any() and floored["tau"].item() == 6.0
    # a missing frame t-1: no valid pixel, nothing marked
    missing = motion_maps(_System(h, w), _batch(1, h, w, valid=False), flow)
    assert not missing["valid"].any() and not missing["mask"].any()
    with pytest.raises(ValueError, match="network's grid"):
        motion_maps(_System(h, w), _batch(1, h, w), flow[:, :, :4])


# ---- figures and README ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fig_tree(tmp_path_factory):
    """The student with sigma^2, M_u, sparsification curves and motion arrays; an ablation without an
    uncertainty head."""
    from umdepth.data.images import write_image

    root = tmp_path_factory.mktemp("figs")
    a = root / "artifacts"
    n, h, w = 2, 12, 40
    rng = np.random.default_rng(1)
    gt = np.full((n, h, w), 10.0, np.float32)
    (a / "prepare_data").mkdir(parents=True)
    np.save(a / "prepare_data/gt_depth.npy", gt)
    for i in range(n):
        write_image(root / f"data/img{i}.png", (rng.random((h, w, 3)) * 255).astype(np.uint8))
    motion = np.zeros((n, h, w), bool)
    motion[:, 4:8, 10:20] = True
    truth = np.zeros((n, h, w), bool)
    truth[:, 4:8, 15:25] = True
    agreement = mask_agreement(motion, truth)
    _metrics(root, "student@seed0", 0.1, motion_mask={**agreement, "flow_provider": "dis"})
    _metrics(root, "ablation_no_uncertainty@seed0", 0.12)
    common = {
        "disp": np.full((n, h, w), 0.1, np.float32),
        "names": np.array(["img a", "img b"]),
        "image_paths": np.array(["data/img0.png", "data/img1.png"]),
    }
    fr = np.linspace(0, 1, 11, dtype=np.float32)
    save_npz(
        a / "evaluate/student@seed0/predictions.npz",
        **common,
        uncert=rng.random((n, h, w)).astype(np.float32) + 0.01,
        refine_mask=rng.random((n, h, w)) > 0.8,
        sparse_fractions=fr,
        sparse_curve_abs_rel=0.1 * (1 - fr),
        sparse_oracle_abs_rel=0.1 * (1 - fr) ** 2,
        sparse_curve_rmse=4 * (1 - fr),
        sparse_oracle_rmse=4 * (1 - fr) ** 2,
        motion_mask=motion,
        motion_valid=np.ones_like(motion),
        flow_residual=(motion * 3.0).astype(np.float16),
        motion_tau=np.array([0.5, 0.5], np.float32),
        truth_dynamic=truth,
    )
    save_npz(a / "evaluate/ablation_no_uncertainty@seed0/predictions.npz", **common)
    cfg = ReportConfig(seeds=(0,), qualitative_images=(0, 1))
    result = build_report(default_mapping(cfg), a, root / "reports")
    return root, result


def test_uncertainty_and_motion_figures_are_drawn(fig_tree):
    root, result = fig_tree
    figs = root / "reports/figures"
    for name in ("uncertainty_kitti.png", "motion_kitti.png"):
        data = (figs / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000
    readme = (root / "reports/README.md").read_text()
    section = readme.split("### `figures/uncertainty_kitti.png`", 1)[1].split("###", 1)[0]
    assert (
        "UM-Depth (ours)" in section and "w/o Uncertainty (no refine) (no uncertainty head)" in section
    )  # skipped, and said so
    assert (
        "`evaluate/student@seed0/predictions.npz`" in section
        and "with the test split's sparsification curves" in section
    )
    # the agreement numbers in the caption are the artifact's (IoU 20/60, precision 20/40, recall 20/40)
    motion = readme.split("### `figures/motion_kitti.png`", 1)[1].split("###", 1)[0]
    assert "IoU 0.333, precision 0.500, recall 0.500" in motion and "`evaluate/student@seed0/metrics.json`" in motion
    md = (root / "reports/tables.md").read_text()
    row = next(
        ln for ln in md.split("## " + TABLES["motion"].title, 1)[1].splitlines() if ln.startswith("| UM-Depth (ours)")
    )
    assert [c.strip() for c in row.strip("|").split("|")][4:9] == ["0.333", "0.500", "0.500", "0.083", "0.083"]


def test_readme_embeds_every_figure_with_a_caption(fig_tree):
    root, _ = fig_tree
    readme = (root / "reports/README.md").read_text()
    pngs = sorted(p.name for p in (root / "reports/figures").glob("*.png"))
    assert pngs and f"## Figures ({len(pngs)})" in readme
    for name in pngs:
        m = re.search(rf"### `figures/{re.escape(name)}`\n\n(.+)\n\n!\[([^\]]+)\]\(figures/{re.escape(name)}\)", readme)
        assert m, name
        assert "evaluate/" in m.group(1) or "artifacts/" in m.group(1) or "metrics.json" in m.group(1), (
            name
        )  # names its artifact


def test_figures_not_drawn_without_their_arrays(tmp_path):
    root = tmp_path
    _metrics(root, "m", 0.1)
    save_npz(
        root / "artifacts/evaluate/m/predictions.npz", disp=np.full((1, 4, 8), 0.1, np.float32), names=np.array(["x"])
    )
    q = QualitativeSpec("k", ("m", "absent"), ("M", "A"), (0,))
    mapping = ReportMapping((), FigureSpec(uncertainty_maps=(q,), motion_masks=(q,), bars=False))
    result = build_report(mapping, root / "artifacts", root / "reports")
    assert not list((root / "reports/figures").glob("*.png")) if (root / "reports/figures").exists() else True
    assert any("uncertainty_k: not drawn" in w for w in result.warnings)
    assert any("motion_k: not drawn" in w for w in result.warnings)
    assert any("no predictions for 'absent'" in w for w in result.warnings)


def test_default_mapping_declares_motion_rows_and_map_figures(tmp_path):
    m = default_mapping(ReportConfig(seeds=(0, 1)))
    motion = [r for r in m.rows if r.table == "motion"]
    assert [(r.model, r.seeds) for r in motion] == [("student", (0, 1))]
    (unc,) = m.figures.uncertainty_maps
    assert unc.models == (
        "student@seed0",
        "ablation_no_flow@seed0",
        "ablation_no_uncertainty@seed0",
        "ablation_uncertainty_no_refine@seed0",
        "ablation_no_prompt@seed0",
        "ablation_resnet34@seed0",
    )
    assert unc.labels[0] == "UM-Depth (ours)"
    assert m.figures.motion_masks[0].models == ("student@seed0",)
    (tmp_path / "m.yaml").write_text(mapping_to_yaml(m))
    assert load_mapping(tmp_path / "m.yaml") == m
    bad = replace(m, figures=replace(m.figures, motion_masks=(QualitativeSpec("x", ("a", "b"), ("one",)),)))
    with pytest.raises(Exception, match=r"figures\.motion_masks\[0\]\.labels"):
        bad.validate()


# ---- bars: whiskers only where seeds measured a spread --------------------------------------------


def _errorbars(fig) -> list:
    from matplotlib.container import ErrorbarContainer

    return [c for ax in fig.axes for c in ax.containers if isinstance(c, ErrorbarContainer)]


def _table_iv(root, seeds: tuple[int, ...]):
    rows = (
        MeasuredRow("IV", "Full", "student", "synthetic-KITTI", seeds=seeds),
        MeasuredRow("IV", "No flow", "ablation_no_flow", "synthetic-KITTI", seeds=seeds, reference="Full"),
    )
    (t,) = resolve_tables(ReportMapping(rows), ArtifactStore(root / "artifacts"), {}, [])
    return t


def test_bars_draw_no_whiskers_for_single_seed_rows(tmp_path):
    from umdepth.reporting.figures import bars_plot, seed_summary

    _metrics(tmp_path, "student@seed0", 0.2)
    _metrics(tmp_path, "ablation_no_flow@seed0", 0.3)
    t = _table_iv(tmp_path, (0,))
    fig = bars_plot(t)
    assert _errorbars(fig) == []
    assert seed_summary(t) == "one seed per row: no whiskers, no spread measured"
    assert seed_summary(t) in fig._suptitle.get_text()
    labels = [x.get_text() for x in fig.axes[0].get_xticklabels()]
    assert labels == ["Full\nsynthetic-KITTI 40×12, n=1", "No flow\nsynthetic-KITTI 40×12, n=1"]


def test_bars_whiskers_are_the_seed_std_of_rows_with_two_or_more(tmp_path):
    from umdepth.reporting.figures import bars_plot, seed_summary

    for k, v in enumerate((0.10, 0.12, 0.14)):  # std 0.02
        _metrics(tmp_path, f"student@seed{k}", v, seed=k)
    _metrics(tmp_path, "ablation_no_flow@seed0", 0.3)  # one seed of three: no whisker
    t = _table_iv(tmp_path, (0, 1, 2))
    fig = bars_plot(t)
    abs_rel = _errorbars(fig)[0]  # first panel: abs_rel
    (segments,) = [c.get_segments() for c in abs_rel.lines[2]]
    assert len(segments) == 1  # only the three-seed row
    (x0, lo), (x1, hi) = segments[0]
    assert x0 == x1 == 0 and lo == pytest.approx(0.12 - 0.02) and hi == pytest.approx(0.12 + 0.02)
    assert seed_summary(t) == "whiskers: ± std over the seeds of rows with two or more, none on rows with one seed"
    assert [x.get_text().rsplit(", ", 1)[1] for x in fig.axes[0].get_xticklabels()] == ["n=3", "n=1"]


# ---- qualitative: evenly spaced images, horizontal row titles, colour bars -------------------------


def test_figure_images_spread_consecutive_choices():
    from umdepth.reporting.figures import figure_images

    assert figure_images((0, 1, 2), 8)[0] == [0, 3, 7]  # j * (N - 1) // (k - 1)
    assert figure_images((2, 3), 10)[0] == [0, 9]
    assert figure_images((0, 1, 2), 3) == ([0, 1, 2], "")  # nothing more stored: as configured
    assert figure_images((5, 1), 8) == ([5, 1], "")  # chosen by hand: kept
    assert figure_images((0, 9), 4) == ([0], "")  # out of range: dropped (the figure warns)
    assert "evenly spaced over the 8 stored" in figure_images((0, 1, 2), 8)[1]


@pytest.fixture(scope="module")
def eight_tree(tmp_path_factory):
    """Eight stored predictions (long KITTI-like split lines) of two models, with dense GT and inputs."""
    from umdepth.data.images import write_image

    root = tmp_path_factory.mktemp("eight")
    a = root / "artifacts"
    n, h, w = 8, 12, 40
    rng = np.random.default_rng(2)
    (a / "prepare_data").mkdir(parents=True)
    np.save(a / "prepare_data/gt_depth.npy", np.full((n, h, w), 10.0, np.float32))
    names = [f"2011_09_26/2011_09_26_drive_0002_sync {i:010d} l" for i in range(n)]
    for i in range(n):
        write_image(root / f"data/img{i}.png", (rng.random((h, w, 3)) * 255).astype(np.uint8))
    for model, d in (("teacher", 0.1), ("student@seed0", 0.12)):
        _metrics(root, model, 0.1)
        save_npz(
            a / f"evaluate/{model}/predictions.npz",
            disp=np.full((n, h, w), d, np.float32) + rng.random((n, h, w)).astype(np.float32) * 0.01,
            names=np.array(names),
            image_paths=np.array([f"data/img{i}.png" for i in range(n)]),
        )
    return root


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_qualitative_rows_are_spread_titled_horizontally_and_have_colour_bars(eight_tree):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from umdepth.reporting.figures import qualitative_plot

    root = eight_tree
    spec = QualitativeSpec("kitti", ("teacher", "student@seed0"), ("T", "S"), (0, 1, 2))
    warnings: list[str] = []
    fig, caption = qualitative_plot(spec, ArtifactStore(root / "artifacts"), root, warnings)
    assert warnings == []
    assert "test images [0, 3, 7] (evenly spaced over the 8 stored test predictions;" in caption
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    titles = [sf._suptitle for sf in fig.subfigs if sf._suptitle is not None and sf._suptitle.get_text()]
    assert [t.get_text().split(":")[0] for t in titles] == ["test image #0", "test image #3", "test image #7"]
    assert titles[1].get_text().endswith("drive_0002_sync 0000000003 l")  # the whole split line
    assert all(t.get_rotation() == 0 for t in titles)
    boxes = [t.get_window_extent(renderer) for t in titles]
    axes = fig.axes  # the subfigures' too
    panels = [ax for ax in axes if ax.images]
    assert len(panels) == 3 * 5  # input, 2 disparities, 2 errors per row
    others = [ax.get_window_extent(renderer) for ax in panels] + [
        ax.title.get_window_extent(renderer) for ax in panels if ax.title.get_text()
    ]
    for i, b in enumerate(boxes):
        assert not any(_overlap(b, o) for o in others), titles[i].get_text()
        assert not any(_overlap(b, c) for c in boxes[i + 1 :])
    bars = [ax for ax in axes if getattr(ax, "_colorbar", None) is not None]
    assert sorted(ax._colorbar.cmap.name for ax in bars) == ["inferno", "magma"]
    (err_bar,) = [ax._colorbar for ax in bars if ax._colorbar.cmap.name == "inferno"]
    assert (err_bar.vmin, err_bar.vmax) == (0.0, 0.3)


# ---- uncertainty maps: one sigma^2 scale -----------------------------------------------------------


def test_uncertainty_rows_share_one_sigma_scale_and_one_colour_bar(fig_tree):
    from umdepth.reporting.map_figures import sigma_scale, uncertainty_plot

    root, _ = fig_tree
    spec = QualitativeSpec("kitti", ("student@seed0",), ("S",), (0, 1))
    fig, caption = uncertainty_plot(spec, ArtifactStore(root / "artifacts"), root, [])
    uncert = np.load(root / "artifacts/evaluate/student@seed0/predictions.npz")["uncert"]
    pooled = np.log10(uncert.astype(np.float64)).ravel()
    lo, hi = np.percentile(pooled, (1, 99))
    assert sigma_scale([uncert[0], uncert[1]]) == pytest.approx((lo, hi))
    sigma = [im for ax in fig.axes for im in ax.images if im.cmap.name == "viridis" and im.get_array().ndim == 2]
    assert len(sigma) == 2 and all(im.get_clim() == pytest.approx((lo, hi)) for im in sigma)
    bars = [ax._colorbar for ax in fig.axes if getattr(ax, "_colorbar", None) is not None]
    assert sorted(b.cmap.name for b in bars) == ["inferno", "viridis"]  # one for sigma^2, one for the error
    assert f"one colour scale for every row: {lo:.2f} to {hi:.2f}" in caption


# ---- motion-mask table: zeros explained, empty sets n/a ----------------------------------------------


def _motion_artifact(root, model: str, tp: int, fp: int, fn: int, pixels: int) -> None:
    agreement = mask_agreement(
        np.array([True] * (tp + fp) + [False] * (pixels - tp - fp)),
        np.array([True] * tp + [False] * fp + [True] * fn + [False] * (pixels - tp - fp - fn)),
    )
    agreement = {k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in agreement.items()}
    write_json(
        root / f"evaluate/{model}/metrics.json",
        {"motion_mask": agreement, "dataset": "d", "resolution": [4, 2]},
    )


def test_motion_table_explains_zeros_and_prints_empty_sets_as_na(tmp_path):
    _motion_artifact(tmp_path, "off", tp=0, fp=300, fn=20, pixels=1000)  # marks pixels, none of them moving
    _motion_artifact(tmp_path, "blank", tp=0, fp=0, fn=20, pixels=1000)  # marks none: precision empty
    _motion_artifact(tmp_path, "still", tp=0, fp=0, fn=0, pixels=1000)  # nothing marked, nothing moving
    rows = tuple(MeasuredRow("motion", m, m, "d") for m in ("off", "blank", "still"))
    warnings: list[str] = []
    (t,) = resolve_tables(ReportMapping(rows), ArtifactStore(tmp_path), {}, warnings)
    text = {r.label: [c.text(3) for c in r.cells] for r in t.rows}
    assert text["off"] == ["0.000", "0.000", "0.000", "0.300", "0.020"]
    assert text["blank"] == ["0.000", "n/a", "0.000", "0.000", "0.020"]
    assert text["still"] == ["n/a", "n/a", "n/a", "0.000", "0.000"]
    assert not any("NaN" in w for w in warnings)  # an empty set is not a failure
    notes = "\n".join(t.notes)
    assert "n/a: an empty set" in notes
    assert (
        "'off': iou / precision / recall 0.000 is a measured zero, not an empty set: no pixel M_flow marks is truly "
        "moving (TP = 0; FP = 300 marked pixels off the moving objects; FN = 20 moving pixels not marked; "
        "1000 valid pixels of 1 images)." in notes
    )
    assert "'blank': iou / recall 0.000 is a measured zero" in notes and "M_flow marks no valid pixel" in notes
    assert "'still': M_flow marks no valid pixel; no valid pixel of these images truly moves." in notes
    md = render_markdown([t])
    assert "| n/a |" in md and "NaN" not in md


# ---- co-moving figure -------------------------------------------------------------------------------


def test_comoving_figure_picks_the_images_with_most_comoving_pixels_and_quotes_the_regions(tmp_path):
    from umdepth.reporting.comoving_figure import comoving_figure, comoving_images, comoving_ratio

    n, h, w = 4, 16, 48
    com = np.zeros((n, h, w), bool)
    com[1, 6:10, 20:28] = True  # 32 px
    com[3, 6:10, 20:24] = True  # 16 px; image 0 and 2 have none
    assert comoving_images(com, 3) == [1, 3] and comoving_images(com, 1) == [1]
    depth = np.full((n, h, w), 20.0, np.float32)
    depth[com] = 10.0  # the vehicle ahead at 10 m ...
    for model, far in (("teacher", 1.0), ("manydepth", 4.0)):
        pred = depth.copy()
        pred[com] *= far  # ... which the multi-frame model puts 4x too far
        save_npz(
            tmp_path / f"evaluate/{model}/predictions.npz",
            disp=(1.0 / pred).astype(np.float32),
            names=np.asarray([f"img{i}" for i in range(n)]),
            truth_comoving=com,
            truth_depth=depth.astype(np.float16),
        )
        write_json(
            tmp_path / f"evaluate/{model}/metrics.json",
            {"regions": {"comoving": {"abs_rel": far - 1.0}, "dynamic": {"abs_rel": 0.5}}, "protocol": "dense"},
        )
    gt = depth[1].astype(np.float32)
    scaled = np.where(com[1], 40.0, 20.0)  # the median (20 m) needs no scaling
    assert comoving_ratio(scaled, gt, com[1]) == pytest.approx(4.0)
    warnings: list[str] = []
    spec = QualitativeSpec("kitti", ("teacher", "manydepth", "missing"), ("Teacher", "ManyDepth-like", "X"), (0, 1))
    png, caption = comoving_figure(spec, ArtifactStore(tmp_path), tmp_path, warnings)
    assert png.startswith(PNG_MAGIC)
    assert "test images [1, 3]" in caption
    assert "Teacher: co-moving Abs Rel 0.000 vs all moving objects 0.500" in caption
    assert "ManyDepth-like: co-moving Abs Rel 3.000" in caption
    assert any("'missing'" in m for m in warnings)
    empty = tmp_path / "none"
    save_npz(empty / "evaluate/teacher/predictions.npz", disp=np.ones((1, h, w), np.float32), names=np.asarray(["a"]))
    warnings = []
    assert comoving_figure(QualitativeSpec("k", ("teacher",)), ArtifactStore(empty), empty, warnings) is None
    assert any("has 'truth_comoving'" in m for m in warnings)


def test_default_mapping_draws_the_comoving_figure_of_the_region_models():
    from umdepth.reporting.mapping import ReportConfig, default_mapping

    (q,) = default_mapping(ReportConfig(seeds=(0, 1))).figures.comoving_maps
    assert q.models == ("teacher", "manydepth@seed0", "student@seed0")
