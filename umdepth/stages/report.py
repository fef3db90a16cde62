"""The ``report`` stage: Tables I-IV, figures and the run's README from ``artifacts/`` only.

Builds the report exactly as ``umdepth report build`` does (:func:`umdepth.reporting.build.report_mapping`
of the ``report`` section, then :func:`umdepth.reporting.build_report`, which also writes
``reports/plots/rows.json`` for ``dvc plots``' per-row charts), and logs it to the tracking run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from umdepth.config import Params
from umdepth.reporting.build import PLOTS_FILE, report_mapping, resolve_curve_stages, row_records
from umdepth.stages.runs import ARTIFACTS
from umdepth.tracking import start_run

__all__ = ["run_report", "resolve_curve_stages", "row_records", "PLOTS_FILE"]


def run_report(params: Params, *, artifacts: str | Path = ARTIFACTS, out: str | Path = "reports") -> Any:
    """Build the report into ``out``; returns the :class:`umdepth.reporting.build.ReportResult`."""
    from umdepth.reporting.build import build_report
    from umdepth.schema import to_dict

    artifacts, out = Path(artifacts), Path(out)
    mapping = report_mapping(params.report, artifacts)
    with start_run(
        params.tracking,
        stage="report",
        params={"report": to_dict(params.report)},
        tags={"umdepth.profile": params.profile},
    ) as tracker:
        result = build_report(mapping, artifacts, out)
        tracker.log_metrics({"report/not_run": result.not_run, "report/warnings": len(result.warnings)})
        tracker.log_files(result.files, out)
    print(
        f"report: {len(result.files)} files in {out}; {result.not_run} measured row(s) not run, "
        f"{len(result.warnings)} warning(s)"
    )
    for w in result.warnings:
        print(f"  warning: {w}")
    return result
