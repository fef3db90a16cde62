"""Tables I–IV and the qualitative figures, rebuilt from tracked artifacts only.

The generator never types a number: a measured cell is read from ``artifacts/`` through the declared
mapping (:mod:`.mapping`, which also documents the artifact schema the stages write); a published
cell is a row of ``published_tables.yaml`` (typed once, checked against the paper's LaTeX).

Modules: :mod:`.mapping` (declared rows, table shapes, artifact schema, ``ReportConfig``),
:mod:`.published` (the paper's numbers, the check against its source), :mod:`.paper_tex` (LaTeX
table parser), :mod:`.artifacts` (reading artifacts, never raising), :mod:`.seeds` (mean ± std,
gap vs seed spread), :mod:`.resolve` (mapping → cells, comparison blocks), :mod:`.tables` (Markdown /
LaTeX with best-per-block bold / CSV),
:mod:`.figures`, :mod:`.map_figures` (uncertainty maps, motion masks), :mod:`.build` (``build_report``),
:mod:`.cli` (``umdepth report ...``).
"""

from __future__ import annotations

from umdepth.lazy import lazy_exports

# Lazy exports: `umdepth --help` imports `umdepth.reporting.cli`, which must not pull in matplotlib.
_EXPORTS = {
    "ReportResult": "build",
    "build_report": "build",
    "TABLES": "mapping",
    "MeasuredRow": "mapping",
    "QualitativeSpec": "mapping",
    "FigureSpec": "mapping",
    "ReportConfig": "mapping",
    "ReportMapping": "mapping",
    "default_mapping": "mapping",
    "load_mapping": "mapping",
    "check_against_paper": "published",
    "load_published": "published",
    "aggregate": "seeds",
    "compare": "seeds",
}
__all__ = list(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
