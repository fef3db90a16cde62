"""The ``report`` stage: Tables I-IV, figures and the run's README from ``artifacts/`` only.

Calls :func:`umdepth.reporting.build_report` with the default mapping of the ``report`` section, and
adds ``reports/plots/rows.json`` (one record per measured row: table, row, every column's mean) for
``dvc plots``' per-row charts. Training-curve stages named without a seed folder
(``train_student``) are resolved to the first seed's run (``train_student/seed<k>``), where the
pipeline writes it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from umdepth.atomic import write_json
from umdepth.config import Params
from umdepth.stages.runs import ARTIFACTS
from umdepth.tracking import start_run

__all__ = ["run_report", "resolve_curve_stages", "row_records", "PLOTS_FILE"]

PLOTS_FILE = Path("plots") / "rows.json"
_LOG = "train_log.jsonl"


def resolve_curve_stages(stages: tuple[str, ...], seeds: tuple[int, ...], artifacts: Path = ARTIFACTS) -> tuple[str, ...]:
    """``train_student`` -> ``train_student/seed<first>`` when only the seed folder holds a log."""
    out = []
    for s in stages:
        if not (artifacts / s / _LOG).is_file() and seeds and (artifacts / s / f"seed{seeds[0]}" / _LOG).is_file():
            out.append(f"{s}/seed{seeds[0]}")
        else:
            out.append(s)
    return tuple(out)


def row_records(tables: Any) -> list[dict[str, Any]]:
    """Every measured depth row with an Abs Rel: ``{"table", "row", "dataset", "resolution", <column>: mean, ...}``.

    Only rows with ``abs_rel`` (DVC's bar template needs the plotted key in every record).
    """
    records = []
    for t in tables:
        for r in t.measured:
            rec: dict[str, Any] = {"table": t.spec.id, "row": r.label, "dataset": r.dataset, "resolution": r.resolution or ""}
            for col, cell in zip(t.spec.columns, r.cells):
                if cell.status == "ok" and cell.stats is not None:
                    rec[col.id] = cell.stats.mean
            if "abs_rel" in rec:
                rec["row"] = f"{t.spec.id}: {r.label}"  # unique across tables (one bar each)
                records.append(rec)
    return records


def run_report(params: Params, *, artifacts: str | Path = ARTIFACTS, out: str | Path = "reports") -> Any:
    """Build the report into ``out``; returns the :class:`umdepth.reporting.build.ReportResult`."""
    from umdepth.reporting.build import build_report
    from umdepth.reporting.mapping import default_mapping
    from umdepth.schema import to_dict

    artifacts, out = Path(artifacts), Path(out)
    cfg = params.report
    cfg = dataclasses.replace(cfg, curve_stages=resolve_curve_stages(tuple(cfg.curve_stages), tuple(cfg.seeds), artifacts))
    mapping = default_mapping(cfg)
    with start_run(params.tracking, stage="report", params={"report": to_dict(cfg)}, tags={"umdepth.profile": params.profile}) as tracker:
        result = build_report(mapping, artifacts, out)
        write_json(out / PLOTS_FILE, row_records(result.tables))
        tracker.log_metrics({"report/not_run": result.not_run, "report/warnings": len(result.warnings)})
        for name in ("tables.md", "README.md"):
            tracker.log_artifact(out / name)
    print(f"report: {len(result.files)} files in {out}; {result.not_run} measured row(s) not run, {len(result.warnings)} warning(s)")
    for w in result.warnings:
        print(f"  warning: {w}")
    return result
