"""``build_report``: the report stage. Reads only ``artifacts/`` (and the packaged published YAML).

Writes into ``out_dir`` (atomically, each file): ``tables.md`` (with a section on the claims of the paper
and their verdicts, :mod:`.claims`), ``tables.tex`` (a fragment to
``\\input``), ``tables.csv``, ``tables.pdf`` (when ``pdflatex`` is on PATH: :mod:`.latex_pdf`),
``metrics.json`` (the headline numbers per row, for ``dvc metrics``: :mod:`.headline`),
``figures/*.png``, ``mapping.yaml`` (the declared mapping used), ``plots/*.csv`` (the training curves per
model family, :mod:`.plot_data`), ``plots/rows.json`` (one record per
measured depth row, for ``dvc plots``) and ``README.md`` (the run: profile, dataset and resolution
of every measured row, git commits, params hashes, every figure embedded with a caption naming what
it shows and the artifacts it came from, warnings, and the SHA-256 of every artifact read). A
partial pipeline still yields a report: what is missing is shown as "not run" and listed under the
warnings. Everything is computed before the first write, so a build that fails (pdflatex rejecting
the tables) leaves the previous report as it was.

The ``report`` stage and ``umdepth report build`` both take :func:`report_mapping` of the params'
``report`` section and call :func:`build_report`: one code path, the same report.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from umdepth.atomic import remove_stale_temporaries, write_bytes, write_json, write_text
from umdepth.reporting.artifacts import TRAIN_LOG, ArtifactStore
from umdepth.reporting.claims import claims_csv_rows, claims_latex, claims_markdown, declare_claims, resolve_claims
from umdepth.reporting.comoving_figure import comoving_figure
from umdepth.reporting.figures import bars_figure, curves_figure, qualitative_figure, seed_summary, trajectory_figure
from umdepth.reporting.headline import HEADLINE_FILE, headline_metrics, write_headline_metrics
from umdepth.reporting.latex_pdf import compile_tables_pdf, find_pdflatex
from umdepth.reporting.map_figures import motion_figure, uncertainty_figure
from umdepth.reporting.mapping import ReportConfig, ReportMapping, default_mapping, mapping_to_yaml
from umdepth.reporting.mechanisms_table import mechanisms_csv_rows, mechanisms_markdown, resolve_mechanisms
from umdepth.reporting.plot_data import write_plot_data
from umdepth.reporting.published import PublishedTable, load_published
from umdepth.reporting.resolve import ResolvedTable, resolve_tables
from umdepth.reporting.tables import render_csv, render_latex, render_markdown

__all__ = [
    "ReportResult",
    "build_report",
    "report_mapping",
    "resolve_curve_stages",
    "row_records",
    "FIGURES_DIR",
    "PLOTS_FILE",
    "TABLES_PDF",
]

FIGURES_DIR = "figures"
PLOTS_FILE = Path("plots") / "rows.json"
TABLES_PDF = "tables.pdf"


def resolve_curve_stages(
    stages: tuple[str, ...], seeds: tuple[int, ...], artifacts: str | os.PathLike[str]
) -> tuple[str, ...]:
    """``train_student`` -> ``train_student/seed<first>`` when only the seed folder holds a log."""
    artifacts = Path(artifacts)
    out = []
    for s in stages:
        if (
            not (artifacts / s / TRAIN_LOG).is_file()
            and seeds
            and (artifacts / s / f"seed{seeds[0]}" / TRAIN_LOG).is_file()
        ):
            out.append(f"{s}/seed{seeds[0]}")
        else:
            out.append(s)
    return tuple(out)


def report_mapping(cfg: ReportConfig, artifacts: str | os.PathLike[str]) -> ReportMapping:
    """The default mapping of a ``report`` section, its training-curve stages resolved in ``artifacts``.

    Curve stages named without a seed folder (``train_student``) become the first seed's run
    (``train_student/seed<k>``) where only that holds a log, as the pipeline writes it.
    """
    cfg = dataclasses.replace(
        cfg, curve_stages=resolve_curve_stages(tuple(cfg.curve_stages), tuple(cfg.seeds), artifacts)
    )
    return default_mapping(cfg)


def row_records(tables: Any) -> list[dict[str, Any]]:
    """Every measured depth row with an Abs Rel: ``{"table", "row", "dataset", "resolution", <column>: mean, ...}``.

    Only rows with ``abs_rel`` (DVC's bar template needs the plotted key in every record).
    """
    records = []
    for t in tables:
        for r in t.measured:
            rec: dict[str, Any] = {
                "table": t.spec.id,
                "row": r.label,
                "dataset": r.dataset,
                "resolution": r.resolution or "",
            }
            for col, cell in zip(t.spec.columns, r.cells):
                if cell.status == "ok" and cell.stats is not None:
                    rec[col.id] = cell.stats.mean
            if "abs_rel" in rec:
                rec["row"] = f"{t.spec.id}: {r.label}"  # unique across tables (one bar each)
                records.append(rec)
    return records


@dataclass(frozen=True)
class ReportResult:
    """What a build wrote, and everything it had to warn about."""

    out_dir: Path
    files: tuple[Path, ...]
    warnings: tuple[str, ...]
    tables: tuple[ResolvedTable, ...]
    latex_log: str | None = None  # pdflatex's log of tables.pdf; None when pdflatex is not installed

    @property
    def not_run(self) -> int:
        """Measured rows without any artifact."""
        return sum(1 for t in self.tables for r in t.measured if not r.found)


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|")


def _alt(name: str) -> str:
    """Markdown image alt text: the figure's file stem (the caption above the image says the rest)."""
    return Path(name).stem


def _readme(
    result_tables: Sequence[ResolvedTable],
    warnings: Sequence[str],
    files: Sequence[Path],
    out: Path,
    store: ArtifactStore,
    built_at: str,
    captions: dict[str, str] | None = None,
) -> str:
    measured = [(t, r) for t in result_tables for r in t.measured]
    provs = [p for _, r in measured for p in r.provenance]

    def seen(key: str) -> str:
        vals = sorted({str(p[key]) for p in provs if key in p})
        return ", ".join(f"`{v}`" for v in vals) if vals else "not recorded in the artifacts"

    n_found = sum(1 for _, r in measured if r.found)
    lines = [
        "# UM-Depth report: description of the run",
        "",
        "Built by `umdepth report build` from the artifacts only. Measured numbers come from the files listed",
        "below through the declared mapping (`mapping.yaml` here; schema in `umdepth/reporting/mapping.py`);",
        "published numbers come from `umdepth/reporting/published_tables.yaml`, typed once from the paper and",
        "checked against its LaTeX source by `tests/test_reporting.py`. Nothing in the tables is typed by hand.",
        "",
        f"- **Profile(s)**: {seen('profile')}",
        f"- **Datasets of the measured rows**: {seen('dataset')}",
        f"- **Git commit(s) of the runs**: {seen('git_commit')}",
        f"- **Params hash(es)**: {seen('params_hash')}",
        f"- **Report built at commit**: `{built_at}`",
        f"- **Measured rows**: {len(measured)} declared, {n_found} with artifacts, {len(measured) - n_found} not run",
        f"- **Warnings**: {len(warnings)} (listed below)",
        "",
        "## Measured rows",
        "",
        "| Table | Row | Dataset | W×H | Artifacts found | Profile | Seeds | Params hash | Git commit |",
        "|:--|:--|:--|:-:|:--|:--|:--|:--|:--|",
    ]
    for t, r in measured:
        ps = r.provenance

        def vals(key: str) -> str:
            return ", ".join(sorted({str(p[key]) for p in ps if key in p})) or "-"

        found = ", ".join(r.found) if r.found else "not run"
        res = (r.resolution or "?").replace("x", "×")
        lines.append(
            f"| {t.spec.id} | {_cell(r.label)} | {_cell(r.dataset)} | {res} | "
            f"{_cell(found)} ({len(r.found)}/{len(r.artifacts)}) | "
            f"{_cell(vals('profile'))} | {_cell(vals('seed'))} | {_cell(vals('params_hash'))} | "
            f"{_cell(vals('git_commit'))} |"
        )
    lines += ["", f"## Figures ({len(captions or {})})", ""]
    for name, caption in sorted((captions or {}).items()):
        lines += [f"### `{FIGURES_DIR}/{name}`", "", caption, "", f"![{_alt(name)}]({FIGURES_DIR}/{name})", ""]
    if not captions:
        lines += ["- none drawn (see the warnings)", ""]
    lines += ["## Files", ""]
    lines += [f"- `{f.relative_to(out)}`" for f in files]
    lines += ["- `README.md` (this file)", "", f"## Warnings ({len(warnings)})", ""]
    lines += [f"- {w}" for w in warnings] if warnings else ["- none"]
    lines += ["", "## Artifacts read", "", "| File | SHA-256 |", "|:--|:--|"]
    lines += [f"| `{p}` | `{h[:16]}` |" for p, h in sorted(store.digests.items())]
    if not store.digests:
        lines.append("| (none) | |")
    return "\n".join(lines) + "\n"


def build_report(
    mapping: ReportMapping,
    artifacts_root: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    repo_root: str | os.PathLike[str] | None = None,
    published: dict[str, PublishedTable] | None = None,
) -> ReportResult:
    """Build every table and figure of the report from ``artifacts_root`` into ``out_dir``.

    Args:
        mapping: the declared rows and figures (:func:`umdepth.reporting.mapping.default_mapping`).
        artifacts_root: the ``artifacts/`` folder (layout: :mod:`umdepth.reporting.mapping`).
        out_dir: where the report goes (``reports/``); stale ``figures/*.png`` of an earlier build
            that this build does not redraw are removed, so no figure outlives its artifacts, and so
            are the temporaries a killed build left (:func:`umdepth.atomic.remove_stale_temporaries`).
        repo_root: what relative image / GT paths in the artifacts are relative to (default: the
            parent of ``artifacts_root``).
        published: the paper's tables (default: the packaged YAML).

    Returns:
        :class:`ReportResult` (files written, warnings, resolved tables, pdflatex's log). Missing
        artifacts never raise.

    Raises:
        umdepth.reporting.latex_pdf.LatexBuildError: pdflatex is installed and fails on ``tables.tex``
            (the message names its log and first error); no file of ``out_dir`` was written.
    """
    mapping.validate()
    root = Path(artifacts_root)
    out = Path(out_dir)
    repo = Path(repo_root) if repo_root is not None else root.resolve().parent
    for folder in (out, out / FIGURES_DIR, out / PLOTS_FILE.parent):
        remove_stale_temporaries(folder)
    warnings: list[str] = []
    store = ArtifactStore(root)
    tables = resolve_tables(mapping, store, published if published is not None else load_published(), warnings)

    figs: dict[str, bytes] = {}
    captions: dict[str, str] = {}

    def add(name: str, png: bytes | None, caption: str) -> None:
        if png is not None:
            figs[name], captions[name] = png, caption

    for q in mapping.figures.qualitative:
        out_fig = qualitative_figure(q, store, repo, warnings, mapping.figures.error_max)
        if out_fig is not None:
            add(f"qualitative_{q.name}.png", *out_fig)
    for q in mapping.figures.uncertainty_maps:
        out_fig = uncertainty_figure(q, store, repo, warnings, mapping.figures.error_max)
        if out_fig is not None:
            add(f"uncertainty_{q.name}.png", *out_fig)
    for q in mapping.figures.motion_masks:
        out_fig = motion_figure(q, store, repo, warnings)
        if out_fig is not None:
            add(f"motion_{q.name}.png", *out_fig)
    for q in mapping.figures.comoving_maps:
        out_fig = comoving_figure(q, store, repo, warnings)
        if out_fig is not None:
            add(f"comoving_{q.name}.png", *out_fig)
    curves = curves_figure(mapping.figures.curve_stages, root, warnings)
    add(
        "training_curves.png",
        curves,
        "Training curves: every `loss/*` term against the step for "
        + ", ".join(f"`{s}`" for s in mapping.figures.curve_stages)
        + " (from `artifacts/<stage>/train_log.jsonl`, else its final `metrics.json`).",
    )
    if mapping.figures.bars:
        for t in tables:
            add(
                f"bars_{t.spec.id}.png",
                bars_figure(t),
                f"{t.spec.title}: bars of {', '.join(t.spec.bar_columns)} for the measured rows, n = seeds per row; "
                f"{seed_summary(t)} (from the `metrics.json` / `odometry.json` each row's Source names).",
            )
    traj_models = mapping.figures.trajectory_models
    if traj_models:
        labels = [
            next((r.label for r in mapping.rows if r.table == "III" and (m == r.model or m in r.artifacts)), m)
            for m in traj_models
        ]
        add(
            "trajectories.png",
            trajectory_figure(traj_models, labels, store, warnings),
            f"Odometry trajectories of {', '.join(labels)} on sequences 09 / 10, 7-DoF aligned to the GT, "
            "seen from above "
            f"(from {', '.join(f'`evaluate/{m}/trajectories/`' for m in traj_models)}).",
        )

    preamble = (
        "# UM-Depth report tables\n\nGenerated by `umdepth report build` from `artifacts/` "
        "(see `README.md` for the run). "
        "Published rows are the paper's numbers as printed, each with its source; measured rows name their dataset, "
        "resolution and artifact. Measured values: 3 decimals as the paper (2 for odometry); mean ± std over seeds."
    )
    claims = resolve_claims(declare_claims(mapping), mapping, tables)
    mech = resolve_mechanisms(mapping, store)
    texts = {
        "tables.md": render_markdown(tables, warnings, preamble, [claims_markdown(claims), mechanisms_markdown(mech)]),
        "tables.tex": render_latex(tables, warnings, [claims_latex(claims)]),
        "tables.csv": render_csv(tables, [*claims_csv_rows(claims), *mechanisms_csv_rows(mech)]),
        "mapping.yaml": "# The declared mapping this report was built from "
        "(umdepth report build --mapping accepts it).\n" + mapping_to_yaml(mapping),
    }
    headline = headline_metrics(mapping, store)
    # The PDF first: if pdflatex rejects the tables, nothing of the previous report has been replaced yet.
    pdflatex = find_pdflatex()
    pdf = compile_tables_pdf(texts["tables.tex"], pdflatex) if pdflatex else None
    if pdf is None:
        stale = (out / TABLES_PDF).is_file()
        print(
            f"report: pdflatex not on PATH, {out / TABLES_PDF} not built"
            + (" (the previous one removed: it would not match tables.tex)" if stale else "")
        )

    fig_dir = out / FIGURES_DIR
    files: list[Path] = []
    for name, png in sorted(figs.items()):
        write_bytes(fig_dir / name, png)
        files.append(fig_dir / name)
    if fig_dir.is_dir():
        for stale_fig in sorted(fig_dir.glob("*.png")):
            if stale_fig.name not in figs:
                stale_fig.unlink()
    for name, text in texts.items():
        write_text(out / name, text)
        files.append(out / name)
    if pdf is not None:
        write_bytes(out / TABLES_PDF, pdf.pdf)
        files.append(out / TABLES_PDF)
    elif (out / TABLES_PDF).is_file():
        (out / TABLES_PDF).unlink()
    write_headline_metrics(out / HEADLINE_FILE, headline)
    files.append(out / HEADLINE_FILE)
    write_json(out / PLOTS_FILE, row_records(tables))
    files.append(out / PLOTS_FILE)
    for name in write_plot_data(root, out / PLOTS_FILE.parent):  # the training curves per model family
        files.append(out / PLOTS_FILE.parent / name)
    from umdepth.tracking import git_commit

    write_text(out / "README.md", _readme(tables, warnings, files, out, store, git_commit(repo), captions))
    files.append(out / "README.md")
    return ReportResult(out, tuple(files), tuple(warnings), tuple(tables), None if pdf is None else pdf.log)
