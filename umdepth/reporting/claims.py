"""The claims of the paper, each tested against the measured rows: gap, seed spread and a verdict.

A claim says that UM-Depth (side *a*) is better than another row (side *b*) on one metric. Its numbers
are the resolved cells of the report tables (:mod:`.resolve`: the artifacts, aggregated over seeds), so
a claim shows exactly what the tables show; nothing here reads a file or types a number.

- ``gap``: how much *a* is better, in the metric's unit: ``mean_b − mean_a`` for a lower-is-better
  metric (``mean_a − mean_b`` otherwise); positive means the claim holds on the means.
- ``spread``: ``std_a + std_b`` (sample std over seeds, :func:`umdepth.reporting.seeds.aggregate`).

Verdict rule (:func:`umdepth.reporting.seeds.compare`; docs/decisions.md, reporting section): with at
least two seeds on both sides, **within noise** when ``|gap| <= spread``, otherwise **supported** when
the gap favours the claim (``gap > 0``) and **contradicted** when it goes against it. With one run on a
side the spread is not measured: **unknown** (the cell names the side with one run). A side whose
artifacts are all missing: **not run**; a side whose artifacts lack the value (no key, NaN, unreadable):
**unknown**, naming the cell's status. Never raises on missing artifacts.

The claims (:func:`declare_claims`, ids in brackets):

- Table I: UM-Depth beats the ManyDepth-like baseline [``kitti.vs_manydepth``] and the single-frame
  teacher (Monodepth2-like) [``kitti.vs_teacher``] on KITTI Abs Rel.
- Table IV, Sec. IV-E: each component helps, the full model beats every ablation row
  [``ablation.<row>``] on Abs Rel, the metric Table IV reports first, except where Sec. IV-E names
  another metric for the row (:data:`ABLATION_METRICS`: RMSE for "w/o Uncertainty (no refine)" and
  "w/o Prompt").
- Abstract: better at dynamic object boundaries [``boundary.vs_manydepth``, ``boundary.vs_teacher``]
  and in texture-less regions [``textureless.vs_manydepth``, ``textureless.vs_teacher``]: the
  per-region Abs Rel (region keys ``boundary`` and ``textureless``, :mod:`umdepth.evaluation.regions`).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from umdepth.reporting.mapping import TABLES, ReportMapping
from umdepth.reporting.resolve import ResolvedTable
from umdepth.reporting.seeds import SeedStats, compare
from umdepth.reporting.tables import latex_escape

__all__ = [
    "ClaimDecl",
    "ClaimSide",
    "ClaimResult",
    "ClaimVerdict",
    "ABLATION_METRICS",
    "CLAIMS_TITLE",
    "FULL_MODEL",
    "BASELINES",
    "declare_claims",
    "resolve_claims",
    "claims_markdown",
    "claims_latex",
    "claims_csv_rows",
    "rule_text",
]

ClaimVerdict = Literal["supported", "contradicted", "within noise", "unknown", "not run"]

CLAIMS_TITLE = "Claims of the paper"
#: The report model of UM-Depth (side a of every claim) and the rows it is claimed to beat.
FULL_MODEL = "student"
BASELINES = ("manydepth", "teacher")
#: Ablation rows for which Sec. IV-E names a metric other than Abs Rel: model -> (column id, the paper's words).
ABLATION_METRICS: dict[str, tuple[str, str]] = {
    "ablation_no_uncertainty": (
        "rmse",
        "Sec. IV-E names RMSE for this row: 'omitting uncertainty estimation and refinement [...] resulted in "
        "significantly higher RMSE values'",
    ),
    "ablation_no_prompt": (
        "rmse",
        "Sec. IV-E names RMSE for this row: 'removing the prompt module, resulted in significantly higher RMSE values'",
    ),
}
_REGION_CLAIMS = (
    ("boundary", "at dynamic-object boundaries (region 'boundary')"),
    ("textureless", "in texture-less regions (region 'textureless')"),
)


@dataclass(frozen=True)
class ClaimDecl:
    """One claim: ``model_a`` (UM-Depth) is better than ``model_b`` on ``column`` of report table ``table``."""

    id: str
    statement: str  # "{b}" stands for the label of side b's row
    table: str  # a TABLES id: where the two rows are read
    column: str  # a column id of that table
    model_a: str
    model_b: str
    paper: str  # where the paper makes the claim
    note: str = ""  # why this metric, when it is not the table's first


@dataclass(frozen=True)
class ClaimSide:
    """One side of a claim: the table row, its cell status and its seed statistics (None: no value)."""

    label: str
    status: str
    stats: SeedStats | None
    n_expected: int
    source: str


@dataclass(frozen=True)
class ClaimResult:
    decl: ClaimDecl
    a: ClaimSide
    b: ClaimSide
    gap: float | None
    spread: float | None
    verdict: ClaimVerdict
    detail: str = ""  # which side has one run / no value

    @property
    def verdict_text(self) -> str:
        return f"{self.verdict} ({self.detail})" if self.detail else self.verdict


def declare_claims(
    mapping: ReportMapping, full: str = FULL_MODEL, baselines: Sequence[str] = BASELINES
) -> tuple[ClaimDecl, ...]:
    """The claims of the paper on the rows of ``mapping`` (ablation claims: one per Table IV row with a reference).

    A claim is declared only where the mapping declares both of its rows (a custom mapping that leaves out
    the baselines has no claim about them); a declared row without artifacts makes the claim not run.
    """
    declared = {(r.table, r.model) for r in mapping.rows}
    claims = [
        ClaimDecl(
            f"kitti.vs_{b}",
            "UM-Depth beats {b} on KITTI Abs Rel",
            "I",
            "abs_rel",
            full,
            b,
            "Table I",
        )
        for b in baselines
    ]
    iv = [r for r in mapping.rows if r.table == "IV"]
    for r in iv:
        ref = next((x for x in iv if x.label == r.reference), None)
        if ref is None:
            continue
        column, note = ABLATION_METRICS.get(r.model, ("abs_rel", ""))
        header = next(c.header for c in TABLES["IV"].columns if c.id == column).rstrip(" ↓↑")
        claims.append(
            ClaimDecl(
                f"ablation.{r.model.removeprefix('ablation_')}",
                f"Each component helps: the full model beats {{b}} on {header}",
                "IV",
                column,
                ref.model,
                r.model,
                "Table IV, Sec. IV-E",
                note,
            )
        )
    for region, where in _REGION_CLAIMS:
        claims += [
            ClaimDecl(
                f"{region}.vs_{b}",
                f"UM-Depth beats {{b}} {where}, Abs Rel",
                "regions",
                region,
                full,
                b,
                "abstract",
            )
            for b in baselines
        ]
    return tuple(c for c in claims if {(c.table, c.model_a), (c.table, c.model_b)} <= declared)


def _side(decl: ClaimDecl, model: str, mapping: ReportMapping, tables: Mapping[str, ResolvedTable]) -> ClaimSide:
    row = next((r for r in mapping.rows if r.table == decl.table and r.model == model), None)
    table = tables.get(decl.table)
    resolved = None
    if row is not None and table is not None:
        resolved = next((r for r in table.measured if r.label == row.label), None)
    if row is None or table is None or resolved is None:
        return ClaimSide(model, "not run", None, 0, f"no row of model '{model}' in table {decl.table} of the mapping")
    cell = resolved.cells[[c.id for c in table.spec.columns].index(decl.column)]
    return ClaimSide(row.label, cell.status, cell.stats, len(row.artifacts), resolved.source)


def _resolve(decl: ClaimDecl, mapping: ReportMapping, tables: Mapping[str, ResolvedTable]) -> ClaimResult:
    a = _side(decl, decl.model_a, mapping, tables)
    b = _side(decl, decl.model_b, mapping, tables)
    decl = dataclasses.replace(decl, statement=decl.statement.replace("{b}", f"'{b.label}'"))
    if a.stats is None or b.stats is None:
        lacking = [s for s in (a, b) if s.stats is None]
        verdict: ClaimVerdict = "not run" if all(s.status == "not run" for s in lacking) else "unknown"
        detail = "; ".join(s.label if s.status == "not run" else f"{s.label}: {s.status}" for s in lacking)
        return ClaimResult(decl, a, b, None, None, verdict, detail)
    lower = next(c.lower_is_better for c in TABLES[decl.table].columns if c.id == decl.column)
    v = compare(b.stats, a.stats) if lower else compare(a.stats, b.stats)
    if v.verdict == "unknown":
        single = [s.label for s in (a, b) if s.stats is not None and s.stats.n < 2]
        return ClaimResult(decl, a, b, v.gap, None, "unknown", "one run: " + " and ".join(single))
    if v.verdict == "within":
        return ClaimResult(decl, a, b, v.gap, v.spread, "within noise")
    return ClaimResult(decl, a, b, v.gap, v.spread, "supported" if v.gap > 0 else "contradicted")


def resolve_claims(
    claims: Sequence[ClaimDecl], mapping: ReportMapping, tables: Sequence[ResolvedTable]
) -> tuple[ClaimResult, ...]:
    """Every claim's gap, spread and verdict (module rule) from the resolved tables of ``mapping``."""
    by_id = {t.spec.id: t for t in tables}
    return tuple(_resolve(c, mapping, by_id) for c in claims)


def rule_text() -> str:
    return (
        "Gap: how much UM-Depth is better (the other row's mean minus UM-Depth's for an error metric), positive when "
        "the claim holds on the means; spread: std + std of the two rows (sample std over seeds). Verdict: with two "
        "or more seeds on both sides, 'within noise' when |gap| ≤ spread, else 'supported' (gap > 0) or "
        "'contradicted' (gap < 0); 'unknown' when a side has one run (no spread measured; the cell names it) or no "
        "value; 'not run' when a side's artifacts are missing. Gap and spread: one decimal more than the values."
    )


def _decimals(r: ClaimResult) -> int:
    return TABLES[r.decl.table].decimals


def _value(s: ClaimSide, decimals: int) -> str:
    if s.stats is None:
        return f"{s.label}: {s.status}"
    text = f"{s.stats.mean:.{decimals}f}"
    if s.stats.std is not None:
        text += f" ± {s.stats.std:.{decimals}f}"
    n = f"{s.stats.n}/{s.n_expected}" if s.stats.n < s.n_expected else str(s.stats.n)
    return f"{s.label}: {text} (n={n})"


def _metric(r: ClaimResult) -> str:
    return next(c.header for c in TABLES[r.decl.table].columns if c.id == r.decl.column)


def _cells(r: ClaimResult) -> list[str]:
    d = _decimals(r)
    gap = "-" if r.gap is None else f"{r.gap:+.{d + 1}f}"
    spread = "-" if r.spread is None else f"{r.spread:.{d + 1}f}"
    claim = r.decl.statement + (f" ({r.decl.note})" if r.decl.note else "")
    rows = _TABLE_NAMES.get(r.decl.table, r.decl.table)
    return [
        r.decl.id,
        claim,
        _metric(r),
        _value(r.a, d),
        _value(r.b, d),
        gap,
        spread,
        r.verdict_text,
        r.decl.paper,
        rows,
    ]


_TABLE_NAMES = {"I": "Table I", "IV": "Table IV", "regions": "per-region table"}
_HEADER = (
    "Id",
    "Claim",
    "Metric",
    "UM-Depth (a)",
    "Compared with (b)",
    "Gap",
    "Spread",
    "Verdict",
    "Claimed in",
    "Measured rows",
)


def _notes(results: Sequence[ClaimResult]) -> list[str]:
    notes = [rule_text()]
    if any(r.decl.table == "regions" for r in results):
        notes.append(
            "Region claims: the per-region table's Abs Rel, scored against the synthetic world's dense truth "
            "(the paper reports no per-region number)."
        )
    return notes


def claims_markdown(results: Sequence[ClaimResult]) -> str:
    """The "Claims of the paper" section of ``tables.md`` (empty text when there is no claim)."""
    if not results:
        return ""
    out = [f"## {CLAIMS_TITLE}", ""]
    out.append("| " + " | ".join(_HEADER) + " |")
    out.append("|" + "|".join((":--", ":--", ":--", ":--", ":--", "--:", "--:", ":--", ":--", ":--")) + "|")
    for r in results:
        out.append("| " + " | ".join(c.replace("|", "\\|") for c in _cells(r)) + " |")
    out += ["", *(f"- {n}" for n in _notes(results))]
    return "\n".join(out) + "\n"


def claims_latex(results: Sequence[ClaimResult]) -> str:
    """The claims as a ``table*`` of ``tables.tex`` (the fragment's ``\\umdepthfit`` and booktabs, as its tables)."""
    if not results:
        return ""
    spec = (
        r">{\raggedright\arraybackslash}p{2.2cm}>{\raggedright\arraybackslash}p{4cm}l"
        r">{\raggedright\arraybackslash}p{2.6cm}>{\raggedright\arraybackslash}p{2.6cm}rr"
        r">{\raggedright\arraybackslash}p{2.2cm}>{\raggedright\arraybackslash}p{1.6cm}"
        r">{\raggedright\arraybackslash}p{1.4cm}"
    )
    out = [
        r"\begin{table*}[t]",
        r"\centering",
        r"\scriptsize",
        r"\setlength{\tabcolsep}{3pt}",
        f"\\caption{{{latex_escape(CLAIMS_TITLE)}}}",
        r"\label{tab:umdepth_claims}",
        f"\\umdepthfit{{\\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(latex_escape(h) for h in _HEADER) + r" \\",
        r"\midrule",
    ]
    for r in results:
        cells = [latex_escape(c) for c in _cells(r)]
        # an id is one word for TeX ("ablation.uncertainty_no_refine"): let it wrap at its dots and underscores
        cells[0] = re.sub(r"(\.|\\_)", r"\1\\allowbreak{}", cells[0])
        out.append(" & ".join(cells) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}}", r"\par\smallskip{\raggedright"]
    out += [f"{latex_escape(n)}\\par" for n in _notes(results)]
    out += ["}", r"\end{table*}"]
    return "\n".join(out) + "\n"


def _num(x: float | None) -> str:
    return "" if x is None else repr(x)


def claims_csv_rows(results: Sequence[ClaimResult]) -> list[dict[str, str]]:
    """One ``tables.csv`` line per claim (table ``claims``, kind ``claim``; full-precision numbers)."""
    rows = []
    for r in results:
        cells = _cells(r)
        a, b = r.a.stats, r.b.stats
        rows.append(
            {
                "table": "claims",
                "row": r.decl.statement,
                "kind": "claim",
                "column": r.decl.column,
                "display": cells[7],
                "status": r.verdict,
                "source": f"a: {r.a.source}; b: {r.b.source}",
                "claim_id": r.decl.id,
                "metric": r.decl.column,
                "side_a": r.a.label,
                "side_b": r.b.label,
                "mean_a": _num(a.mean if a else None),
                "std_a": _num(a.std if a else None),
                "n_a": str(0 if a is None else a.n),
                "mean_b": _num(b.mean if b else None),
                "std_b": _num(b.std if b else None),
                "n_b": str(0 if b is None else b.n),
                "gap": _num(r.gap),
                "spread": _num(r.spread),
                "verdict": r.verdict,
            }
        )
    return rows
