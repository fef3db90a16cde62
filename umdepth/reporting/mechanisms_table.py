"""The "Mechanisms" section of the report: what each mechanism of UM-Depth does, per Table IV row and seed.

Read from each row's ``evaluate/<model>[@seed<k>]/metrics.json`` (:mod:`umdepth.stages.evaluate`); nothing here
computes a metric. Four tables, one line per seed artifact and, where a row has several seeds with a value,
a ``mean ± std`` line (sample std, :func:`umdepth.reporting.seeds.aggregate`):

- motion mask M_flow (eq. (12)) against the truth's moving objects: precision / recall / IoU with the run's
  own flow and with the oracle (true) flow, both under the run's threshold rule, once with its teacher's depth
  and pose (``mechanisms.motion.run`` / ``.oracle``: what training gets) and once with the true depth and pose
  (``mechanisms.motion.truth_run`` / ``.truth_oracle``: the upper bound of the flow source and rule);
- refinement and uncertainty: Abs Rel of D_pre (eq. (19)) and of the refined D (eq. (22)) on the pixels M_u
  (eq. (20)) replaces (``mechanisms.refine``), and AUSE / AURG (Abs Rel) of sigma^2 ranking the errors of
  D_pre and of D (``mechanisms.uncertainty.pre`` / ``.post``);
- per-region Abs Rel (``regions.<region>.abs_rel``, :mod:`umdepth.evaluation.regions`).

A key an artifact lacks (an older evaluation, a model without the head or the triplet term) prints ``n/a``;
an artifact that does not exist prints ``not run``. Never raises on what the artifacts hold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.mapping import ReportMapping
from umdepth.reporting.seeds import SeedStats, aggregate

__all__ = [
    "MECHANISMS_TITLE",
    "MECHANISM_GROUPS",
    "MechanismColumn",
    "MechanismLine",
    "resolve_mechanisms",
    "mechanisms_markdown",
    "mechanisms_csv_rows",
]

MECHANISMS_TITLE = "Mechanisms"
_FILE = "metrics.json"
_DECIMALS = 3


@dataclass(frozen=True)
class MechanismColumn:
    """One column: its id (``tables.csv``), header and the dotted key of ``metrics.json``."""

    id: str
    header: str
    key: str


#: (sub-table title, its columns), in the order the section prints them.
MECHANISM_GROUPS: tuple[tuple[str, tuple[MechanismColumn, ...]], ...] = (
    (
        "motion mask M_flow (eq. (12)) vs the truth's moving objects, run's rule, teacher depth and pose",
        tuple(
            MechanismColumn(f"mflow_{src}_{m}", f"{label} {head}", f"mechanisms.motion.{src}.{m}")
            for src, label in (("run", "run flow"), ("oracle", "oracle flow"))
            for m, head in (("precision", "P"), ("recall", "R"), ("iou", "IoU"))
        ),
    ),
    (
        "motion mask M_flow (eq. (12)) with the true depth and pose: the upper bound of each flow under the run's rule",
        tuple(
            MechanismColumn(f"mflow_{src}_{m}", f"{label} {head}", f"mechanisms.motion.{src}.{m}")
            for src, label in (("truth_run", "run flow"), ("truth_oracle", "oracle flow"))
            for m, head in (("precision", "P"), ("recall", "R"), ("iou", "IoU"))
        ),
    ),
    (
        "refinement on M_u (eq. (20)) and uncertainty calibration of sigma^2 on D_pre / D_post",
        (
            MechanismColumn("refine_abs_rel_pre", "M_u Abs Rel D_pre", "mechanisms.refine.abs_rel_pre"),
            MechanismColumn("refine_abs_rel_post", "M_u Abs Rel D_post", "mechanisms.refine.abs_rel_post"),
            MechanismColumn("ause_pre", "AUSE D_pre", "mechanisms.uncertainty.pre.ause_abs_rel"),
            MechanismColumn("ause_post", "AUSE D_post", "mechanisms.uncertainty.post.ause_abs_rel"),
            MechanismColumn("aurg_pre", "AURG D_pre", "mechanisms.uncertainty.pre.aurg_abs_rel"),
            MechanismColumn("aurg_post", "AURG D_post", "mechanisms.uncertainty.post.aurg_abs_rel"),
        ),
    ),
    (
        "per-region Abs Rel (dense truth)",
        tuple(
            MechanismColumn(f"region_{r}", head, f"regions.{r}.abs_rel")
            for r, head in (
                ("dynamic", "dynamic"),
                ("boundary", "boundary"),
                ("static", "static"),
                ("textureless", "texture-less"),
                ("comoving", "co-moving"),
            )
        ),
    ),
)
_COLUMNS: tuple[MechanismColumn, ...] = tuple(c for _, cols in MECHANISM_GROUPS for c in cols)


@dataclass(frozen=True)
class MechanismLine:
    """One line of the section: a seed artifact (``kind`` "seed") or a row's mean over seeds ("mean").

    Attributes:
        label: the Table IV row label.
        seed: the seed (``"-"`` for an unseeded row, ``"mean ± std"`` on a mean line).
        kind: ``"seed"`` or ``"mean"``.
        source: ``evaluate/<artifact>/metrics.json`` (all of the row's on a mean line).
        found: whether the artifact exists (a mean line: whether any seed's does).
        values: column id -> the value (a seed line) or :class:`SeedStats` (a mean line); None: n/a.
    """

    label: str
    seed: str
    kind: str
    source: str
    found: bool
    values: dict[str, float | SeedStats | None]


def resolve_mechanisms(mapping: ReportMapping, store: ArtifactStore) -> list[MechanismLine]:
    """The section's lines for every Table IV row of ``mapping`` (the full model and each ablation)."""
    lines: list[MechanismLine] = []
    for row in (r for r in mapping.rows if r.table == "IV"):
        per_seed: list[MechanismLine] = []
        for k, artifact in enumerate(row.artifacts):
            status, _, _ = store.load(artifact, _FILE)
            values: dict[str, float | SeedStats | None] = {}
            for c in _COLUMNS:
                got = store.lookup(artifact, _FILE, c.key)
                values[c.id] = got.value if got.status == "ok" else None
            per_seed.append(
                MechanismLine(
                    row.label,
                    str(row.seeds[k]) if row.seeds else "-",
                    "seed",
                    f"evaluate/{artifact}/{_FILE}",
                    status != "not run",
                    values,
                )
            )
        lines += per_seed
        if len(per_seed) > 1:
            means: dict[str, float | SeedStats | None] = {}
            for c in _COLUMNS:
                vals = [v for ln in per_seed if isinstance(v := ln.values[c.id], float)]
                means[c.id] = aggregate(vals) if vals else None
            lines.append(
                MechanismLine(
                    row.label,
                    "mean ± std",
                    "mean",
                    "; ".join(ln.source for ln in per_seed),
                    any(ln.found for ln in per_seed),
                    means,
                )
            )
    return lines


def _text(line: MechanismLine, column: str) -> str:
    if not line.found:
        return "not run"
    v = line.values[column]
    if v is None:
        return "n/a"
    if isinstance(v, SeedStats):
        if v.std is None:
            return f"{v.mean:.{_DECIMALS}f} (n=1)"
        return f"{v.mean:.{_DECIMALS}f} ± {v.std:.{_DECIMALS}f}"
    return f"{v:.{_DECIMALS}f}"


def mechanisms_markdown(lines: Sequence[MechanismLine]) -> str:
    """The "Mechanisms" section of ``tables.md`` (empty text without any line)."""
    if not lines:
        return ""
    out = [
        f"## {MECHANISMS_TITLE}",
        "",
        "Per Table IV row and seed, from each evaluation's `metrics.json` (mean ± std: sample std over the seeds "
        "with a value; `n/a`: the artifact lacks the key, e.g. a model without the head or the triplet term). "
        "M_flow is scored on the whole test split; the refinement and AUSE / AURG on the test split's protocol; "
        "D_post is the refined output D of eq. (22) (D_post of eq. (21) on M_u, D_pre elsewhere).",
        "",
    ]
    for title, cols in MECHANISM_GROUPS:
        out += [f"### {MECHANISMS_TITLE}: {title}", ""]
        out.append("| " + " | ".join(["Method", "Seed", *(c.header for c in cols), "Source"]) + " |")
        out.append("|" + "|".join([":--", ":-:", *(["--:"] * len(cols)), ":--"]) + "|")
        for ln in lines:
            cells = [ln.label, ln.seed, *(_text(ln, c.id) for c in cols), ln.source]
            out.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def mechanisms_csv_rows(lines: Sequence[MechanismLine]) -> list[dict[str, str]]:
    """One ``tables.csv`` line per section line x column (table ``mechanisms``; full-precision numbers).

    ``row`` is the label with its seed (``"<label> @seed<k>"``) on a seed line and the label on a mean line;
    ``status``: ``ok``, ``n/a`` or ``not run``.
    """
    out = []
    for ln in lines:
        row = ln.label if ln.kind == "mean" or ln.seed == "-" else f"{ln.label} @seed{ln.seed}"
        for c in _COLUMNS:
            v = ln.values[c.id]
            value = std = n = ""
            if isinstance(v, SeedStats):
                value, std, n = repr(v.mean), "" if v.std is None else repr(v.std), str(v.n)
            elif isinstance(v, float):
                value, n = repr(v), "1"
            status = "not run" if not ln.found else ("n/a" if v is None else "ok")
            out.append(
                {
                    "table": "mechanisms",
                    "row": row,
                    "kind": ln.kind,
                    "column": c.id,
                    "value": value,
                    "std": std,
                    "n_seeds": n,
                    "display": _text(ln, c.id),
                    "status": status,
                    "source": ln.source,
                    "metric": c.key,
                }
            )
    return out
