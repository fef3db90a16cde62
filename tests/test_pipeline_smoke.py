"""The whole paper graph on the smoke profile: `dvc repro` from a clean copy of the repository.

Checks that the report holds Tables I-IV with every expected row, that every measured number is the
value of the artifact it names, that the paper rows are the published data, that a second `dvc repro`
is a no-op, and that changing one ablation's override re-runs only that row, its evaluation and the
report.

The graph itself (one `dvc repro` of 31 stages, a few minutes on 2 cores) and the report checks run in
the default test run: CI runs the whole graph. The re-run checks (another ~1.5 min) and `umdepth compare`
are marked slow (`make test-slow`).
"""

from __future__ import annotations

import csv
import io
import json
import math

import pytest
import yaml

from tests.repo_copy import BIN, run
from tests.repo_copy import copy_repo as _copy_repo


def _run(cmd: list[str], cwd) -> str:
    return run(cmd, cwd, timeout=1500)


pytestmark = pytest.mark.timeout(1800)


def _dig(data: dict, key: str):
    node = data
    for part in key.split("."):
        node = node[part]
    return node


@pytest.fixture(scope="module")
def smoke_repo(tmp_path_factory):
    pytest.importorskip("dvc")
    root = tmp_path_factory.mktemp("smoke_repo")
    _copy_repo(root)
    _run(["git", "init", "-q"], root)
    _run([str(BIN / "python"), "-m", "umdepth.cli", "config", "apply-profile", "smoke"], root)
    out = _run(["dvc", "repro"], root)
    return root, out


def test_every_stage_ran_and_the_report_has_every_table_and_row(smoke_repo):
    root, out = smoke_repo
    from umdepth.config import load_params
    from umdepth.reporting.mapping import TABLES, default_mapping

    params = load_params(root / "params.yaml")
    stages = set(yaml.safe_load((root / "dvc.lock").read_text())["stages"])
    expected = {
        "train_teacher",
        "train_student@0",
        "train_baseline@manydepth-0",
        "train_odometry",
        "train_cityscapes",
        "report",
        *(f"train_ablation@{r}-0" for r in params.ablations),
        *(f"evaluate_ablation@{r}-0" for r in params.ablations),
    }
    assert expected <= stages, expected - stages
    md = (root / "reports" / "tables.md").read_text()
    for table in ("I", "II", "III", "IV"):
        assert TABLES[table].title in md
    mapping = default_mapping(params.report)
    for row in mapping.rows:
        assert f"| {row.label} |" in md, row.label
    assert "| not run" not in md  # no row of any table (the claims' note names the word)
    for name in ("tables.tex", "tables.csv", "README.md", "plots/rows.json"):
        assert (root / "reports" / name).is_file()
    assert (root / "reports" / "figures" / "training_curves.png").is_file()
    assert (root / "reports" / "figures" / "trajectories.png").is_file()


def test_measured_numbers_equal_their_artifacts_and_paper_rows_the_published_data(smoke_repo):
    root, _ = smoke_repo
    from umdepth.config import load_params
    from umdepth.reporting.mapping import TABLES, default_mapping
    from umdepth.reporting.published import load_published

    params = load_params(root / "params.yaml")
    rows = list(csv.DictReader(io.StringIO((root / "reports" / "tables.csv").read_text())))
    declared = {(r.table, r.label): r for r in default_mapping(params.report).rows}
    measured = [r for r in rows if r["kind"] == "measured"]
    assert measured
    checked = 0
    for r in measured:
        decl = declared[(r["table"], r["row"])]
        spec = TABLES[r["table"]]
        col = next(c for c in spec.columns if c.id == r["column"])
        values = []
        for artifact in decl.artifacts:
            data = json.loads((root / "artifacts" / "evaluate" / artifact / spec.file).read_text())
            try:
                values.append(_dig(data, col.key))
            except KeyError:
                values.append(_dig(data, col.fallback)) if col.fallback else None
        values = [v for v in values if v is not None]
        if not values or r["value"] == "":
            continue
        assert math.isclose(float(r["value"]), sum(values) / len(values), rel_tol=1e-12, abs_tol=1e-12), (
            r["table"],
            r["row"],
            r["column"],
        )
        checked += 1
    assert checked >= len(measured) * 0.9  # a few cells may be NaN (e.g. an empty region)
    published = load_published()
    paper_rows = [r for r in rows if r["kind"] == "published"]
    assert paper_rows
    for r in paper_rows:
        table = published[r["table"]]
        match = [
            row
            for row in table.rows
            if (row.display or row.method) == r["row"] and (row.resolution or "") == r["resolution"]
        ]
        assert len(match) == 1, (r["table"], r["row"], r["resolution"])
        printed = match[0].values[list(table.columns).index(r["column"])]
        assert r["display"] == ("-" if printed is None else printed), (r["table"], r["row"], r["column"])


def test_dvc_plots_show_renders_with_the_offline_template_by_default(smoke_repo):
    """A plain `dvc plots show` picks dvc_plots/offline.html (.dvc/config) and its page loads vega from
    the committed vendor/ files, never from a CDN (which renders blank without network access)."""
    import re

    root, _ = smoke_repo
    _run(["dvc", "plots", "show", "-o", "dvc_plots"], root)
    html = (root / "dvc_plots" / "index.html").read_text(encoding="utf-8")
    scripts = re.findall(r'<script src="([^"]+)"', html)
    assert sorted(scripts) == ["vendor/vega-embed.min.js", "vendor/vega-lite.min.js", "vendor/vega.min.js"]
    assert all((root / "dvc_plots" / s).stat().st_size > 50_000 for s in scripts)
    assert "cdn.jsdelivr" not in html and not any(s.startswith(("http:", "https:", "//")) for s in scripts)
    assert html.count("vegaEmbed(") >= 3  # the training curves and per-row metric plots are there


#: the stages that render or index the datasets
PREPARE_STAGES = ("prepare_kitti_raw", "prepare_odometry", "prepare_cityscapes")


def _changed_stages(root) -> set[str]:
    return set(json.loads(_run(["dvc", "status", "--json"], root) or "{}"))


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        # table titles and row labels: only the report reads them
        ("umdepth/reporting/mapping.py", lambda stage: stage == "report"),
        # the depth protocol: the evaluations and the report; no training (its validation cannot change weights)
        ("umdepth/evaluation/depth_protocol.py", lambda stage: stage == "report" or stage.startswith("evaluate")),
        # the renderer: the prepare stages; the ones below re-run only if the prepared data changes
        ("umdepth/data/synthetic/world.py", lambda stage: stage in PREPARE_STAGES),
    ],
)
def test_touching_one_module_marks_only_the_stages_whose_outputs_it_can_change(smoke_repo, path, expected):
    root, _ = smoke_repo
    source = root / path
    text = source.read_text()
    source.write_text(text + "\n# touched\n")
    try:
        changed = _changed_stages(root)
    finally:
        source.write_text(text)
    assert changed and all(expected(stage) for stage in changed), sorted(changed)
    if "evaluation" in path:
        assert any(stage.startswith("evaluate") for stage in changed)
    assert not _changed_stages(root)


def test_a_student_only_objective_knob_in_training_defaults_leaves_the_teacher_stage_alone(smoke_repo):
    root, _ = smoke_repo
    params = root / "params.yaml"
    text = params.read_text()
    edited = text.replace("        margin: 0.65", "        margin: 0.5", 1)
    assert edited != text
    params.write_text(edited)
    try:
        changed = _changed_stages(root)
    finally:
        params.write_text(text)
    assert "train_teacher" not in changed and "train_student@0" in changed and "train_odometry" in changed, changed
    assert not _changed_stages(root)


def test_metrics_diff_reads_the_committed_reference_and_exp_show_only_changed_stays_narrow(smoke_repo):
    """reports/metrics.json is the one DVC metric; committed with dvc.lock it is the reference that
    `dvc metrics diff` and `dvc exp show --only-changed` compare against."""
    root, _ = smoke_repo
    shown = json.loads(_run(["dvc", "metrics", "show", "--json"], root))
    (workspace,) = shown.values()  # one revision: the workspace
    files = workspace["data"]
    assert list(files) == ["reports/metrics.json"], list(files)

    def leaves(node):
        return [x for v in node.values() for x in leaves(v)] if isinstance(node, dict) else [node]

    values = leaves(files["reports/metrics.json"]["data"])
    assert values and all(isinstance(v, (int, float)) for v in values)
    git = ["git", "-c", "user.name=umdepth", "-c", "user.email=umdepth@localhost"]
    _run(["git", "add", "-A"], root)
    _run([*git, "commit", "-qm", "reference"], root)
    assert json.loads(_run(["dvc", "metrics", "diff", "--json"], root)) == {}
    try:
        _run(["dvc", "exp", "run", "-S", "report.error_max=0.25"], root)
        table = _run(["dvc", "exp", "show", "--only-changed", "--csv"], root)
        header = next(csv.reader(io.StringIO(table)))
        assert "report.error_max" in header and len(header) < 40, header
    finally:  # back to the committed reference: params, lock and metrics from git, the outputs from the cache
        _run(["git", "checkout", "--", "."], root)
        _run(["dvc", "checkout", "-f"], root)
    assert not _changed_stages(root)


@pytest.mark.slow
def test_second_repro_is_a_noop_and_one_ablation_change_reruns_only_its_row(smoke_repo):
    root, _ = smoke_repo
    again = _run(["dvc", "repro"], root)
    assert "Running stage" not in again
    params_path = root / "params.yaml"
    text = params_path.read_text()
    new = text.replace(
        "  no_prompt:\n    model: {pbu: {prompt: false}}",
        "  no_prompt:\n    model: {pbu: {prompt: false, refine_hidden: 6}}",
    )
    assert new != text
    params_path.write_text(new)
    # `dvc repro --dry` lists only the first changed stage (it cannot know that its outputs will
    # change), so the edit is reproduced for real: the smoke stages take seconds.
    out = _run(["dvc", "repro"], root)
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert ran == {"train_ablation@no_prompt-0", "evaluate_ablation@no_prompt-0", "report"}, ran
    params_path.write_text(text)
    _run(["dvc", "repro"], root)
    assert "Running stage" not in _run(["dvc", "repro"], root)


@pytest.mark.slow
def test_compare_prints_the_ablation_rows(smoke_repo):
    root, _ = smoke_repo
    table = _run([str(BIN / "python"), "-m", "umdepth.cli", "compare"], root)
    assert "ablation_no_prompt" in table and "student" in table and "abs_rel" in table
    as_csv = _run(
        [str(BIN / "python"), "-m", "umdepth.cli", "compare", "--csv", "--profile", "smoke", "--seed", "0"], root
    )
    rows = list(csv.DictReader(io.StringIO(as_csv)))
    assert {r["model"] for r in rows} == {
        "ablation_no_flow",
        "ablation_no_uncertainty",
        "ablation_uncertainty_no_refine",
        "ablation_no_prompt",
        "ablation_resnet34",
        "student",
    }
    metrics = json.loads((root / "artifacts" / "evaluate" / "student@seed0" / "metrics.json").read_text())
    assert float(next(r for r in rows if r["model"] == "student")["abs_rel"]) == metrics["abs_rel"]
    from_mlflow = _run([str(BIN / "python"), "-m", "umdepth.cli", "compare", "--source", "mlflow", "--csv"], root)
    assert float(
        next(r for r in csv.DictReader(io.StringIO(from_mlflow)) if r["model"] == "student")["abs_rel"]
    ) == pytest.approx(metrics["abs_rel"])


@pytest.mark.slow
def test_a_failing_report_stage_leaves_every_report_file_in_place(smoke_repo):
    import hashlib

    from tests.repo_copy import try_run

    root, _ = smoke_repo
    files = sorted(p for p in (root / "reports").rglob("*") if p.is_file() and ".gitignore" not in p.name)
    assert any(p.name == "tables.md" for p in files)
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in files}
    params = root / "params.yaml"
    text = params.read_text()
    bad = text.replace("  error_max: 0.3", "  error_max: high", 1)
    assert bad != text
    params.write_text(bad)
    try:
        proc = try_run(["dvc", "repro"], root)
        assert proc.returncode != 0 and "error_max" in proc.stderr
        assert {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.exists()} == before
        assert all(p.exists() for p in files)
    finally:
        params.write_text(text)


@pytest.mark.slow
def test_every_plot_renders_in_a_real_browser_with_its_axes_and_no_chart_twice(smoke_repo, tmp_path):
    """`dvc plots show` opened in headless Chromium (Debian's `chromium`): one SVG chart per declared plot,
    each with its title and both axis titles, no title twice, and a screenshot that is not blank."""
    import re
    import shutil
    import subprocess

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    root, _ = smoke_repo
    _run(["dvc", "plots", "show", "-o", "dvc_plots"], root)
    page = (root / "dvc_plots" / "index.html").as_uri()
    flags = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=20000"]
    dom = subprocess.run([*flags, "--dump-dom", page], capture_output=True, text=True, timeout=120, check=True).stdout
    declared = []
    for entry in yaml.safe_load((root / "dvc.yaml").read_text())["plots"]:
        ((name, props),) = entry.items()
        declared.append(props)
    svgs = re.findall(r'<svg[^>]*class="marks".*?</svg>', dom, flags=re.S)  # the charts, not the menu icons
    assert len(svgs) == len(declared), (len(svgs), len(declared))
    titles = []
    for svg in svgs:
        text = " ".join(re.findall(r">([^<>]+)</text>", svg))
        props = next(p for p in declared if p["title"].replace("&", "&amp;") in text)
        titles.append(props["title"])
        assert props["x_label"] in text and props["y_label"].replace("&", "&amp;") in text, props["title"]
        assert svg.count("<path") > 3  # axes, ticks and the data marks
    assert len(set(titles)) == len(titles) == len(declared)
    shot = tmp_path / "plots.png"
    subprocess.run([*flags, f"--screenshot={shot}", "--window-size=1400,4000", page], capture_output=True, timeout=120)
    assert shot.is_file() and shot.stat().st_size > 20_000
