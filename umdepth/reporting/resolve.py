"""Turn the declared mapping into table contents: published cells from the YAML, measured cells
from the artifacts (aggregated over seeds), plus the warnings a partial or mixed run deserves.

Nothing is typed here: a measured cell holds the artifact's value (or the seeds' mean ± std), a
published cell holds the string the paper prints, and every row says where it comes from.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from umdepth.reporting.artifacts import ArtifactStore, Lookup
from umdepth.reporting.mapping import EVALUATE_DIR, TABLES, MeasuredRow, ReportMapping, TableSpec
from umdepth.reporting.published import PublishedTable
from umdepth.reporting.seeds import GapVerdict, SeedStats, aggregate, compare

__all__ = [
    "Cell",
    "ResolvedRow",
    "ResolvedTable",
    "resolve_tables",
    "WITHIN_MARK",
    "TABLE_ORDER",
    "PAPER_ROW",
    "with_blocks",
    "motion_zero_notes",
]

WITHIN_MARK = "†"
#: How the report names the paper's own rows (``display`` in published_tables.yaml); each closes a block of its table.
PAPER_ROW = "UM-Depth (paper)"
TABLE_ORDER = ("I", "II", "III", "IV", "regions", "motion", "uncertainty")
CellStatus = Literal["ok", "published", "not reported", "not run", "no key", "NaN", "n/a", "unreadable"]


@dataclass(frozen=True)
class Cell:
    """One table cell. ``printed``: a published value as printed; ``stats``: a measured value."""

    status: CellStatus
    printed: str | None = None
    stats: SeedStats | None = None
    n_expected: int = 1
    verdict: GapVerdict | None = None

    def text(self, decimals: int) -> str:
        """The cell as shown: ``0.123``, ``0.123 ± 0.004``, ``…†`` within the seed spread, ``not run``, ``n/a``."""
        if self.status == "published":
            return str(self.printed)
        if self.status == "not reported":
            return "-"
        if self.status != "ok" or self.stats is None:
            return self.status
        s = f"{self.stats.mean:.{decimals}f}"
        if self.stats.std is not None:
            s += f" ± {self.stats.std:.{decimals}f}"
        if self.n_expected > 1 and self.stats.n < self.n_expected:
            s += f" (n={self.stats.n}/{self.n_expected})"
        if self.verdict is not None and self.verdict.within:
            s += WITHIN_MARK
        return s


@dataclass(frozen=True)
class ResolvedRow:
    kind: Literal["published", "measured"]
    label: str
    train: str
    dataset: str
    resolution: str | None  # "WxH"
    source: str
    cells: tuple[Cell, ...]
    artifacts: tuple[str, ...] = ()  # evaluate/<artifact> folders declared
    found: tuple[str, ...] = ()  # the ones that exist
    provenance: tuple[dict[str, Any], ...] = ()  # per found artifact
    reference: str | None = None
    block: str = ""  # rows of one block are comparable (best-per-column marking): see comparison_block


@dataclass(frozen=True)
class ResolvedTable:
    spec: TableSpec
    rows: tuple[ResolvedRow, ...]
    notes: tuple[str, ...]

    @property
    def measured(self) -> tuple[ResolvedRow, ...]:
        return tuple(r for r in self.rows if r.kind == "measured")


def _published_rows(pub: PublishedTable, spec: TableSpec) -> list[ResolvedRow]:
    order = [pub.columns.index(c.id) for c in spec.columns]  # the YAML's column ids are the table's (tested)
    rows = []
    for r in pub.rows:
        cells = tuple(
            Cell("not reported") if r.values[i] is None else Cell("published", printed=r.values[i]) for i in order
        )
        rows.append(ResolvedRow("published", r.name, r.train, r.data, r.resolution, f"published: {r.source}", cells))
    return rows


def _source_text(spec: TableSpec, row: MeasuredRow) -> str:
    if row.seeds:
        seeds = ",".join(str(s) for s in row.seeds)
        return f"measured: {EVALUATE_DIR}/{row.model}@seed{{{seeds}}}/{spec.file} ({len(row.seeds)} seeds)"
    return f"measured: {EVALUATE_DIR}/{row.model}/{spec.file}"


def _agree(values: Sequence[Any]) -> tuple[Any, bool]:
    distinct = sorted({str(v) for v in values})
    return (values[0] if values else None), len(distinct) <= 1


def _measured_row(spec: TableSpec, row: MeasuredRow, store: ArtifactStore, warnings: list[str]) -> ResolvedRow:
    where = f"Table {spec.id}, row '{row.label}'"
    status = {a: store.load(a, spec.file) for a in row.artifacts}
    found = tuple(a for a, (st, _, _) in status.items() if st == "ok")
    missing = [a for a, (st, _, _) in status.items() if st == "not run"]
    broken = [msg for st, _, msg in status.values() if st == "unreadable"]
    for msg in broken:
        warnings.append(f"{where}: {msg}")
    if not found:
        if missing:
            paths = ", ".join(str(store.path(a, spec.file)) for a in missing)
            warnings.append(f"{where}: not run — missing {paths}")
        bad: Any = "not run" if missing and not broken else "unreadable"
        cells = tuple(Cell(bad, n_expected=len(row.artifacts)) for _ in spec.columns)
        return ResolvedRow(
            "measured",
            row.label,
            row.train,
            row.dataset,
            row.resolution,
            _source_text(spec, row),
            cells,
            row.artifacts,
            (),
            (),
            row.reference,
        )
    if missing:
        warnings.append(
            f"{where}: {len(missing)} of {len(row.artifacts)} seed artifacts missing ({', '.join(missing)}); "
            f"aggregated over the {len(found)} present"
        )

    prov = tuple(store.provenance(a, spec.file) for a in found)
    seed_of = dict(zip(row.artifacts, row.seeds))
    for a, p in zip(found, prov):
        seed = seed_of.get(a)
        if seed is not None and "seed" in p and p["seed"] != seed:
            warnings.append(f"{where}: {store.path(a, spec.file)} says seed {p['seed']}, expected {seed}")
    datasets = [p["dataset"] for p in prov if "dataset" in p]
    dataset, same = _agree(datasets)
    if not same:
        warnings.append(f"{where}: seed artifacts disagree on the dataset ({sorted(set(map(str, datasets)))})")
    if dataset is None:
        dataset = row.dataset
        warnings.append(f"{where}: artifact names no 'dataset'; showing the declared {row.dataset!r}")
    elif str(dataset) != row.dataset:
        warnings.append(
            f"{where}: artifact dataset {dataset!r} differs from the declared {row.dataset!r}; showing the artifact's"
        )
    resolutions = [p["resolution"] for p in prov if "resolution" in p]
    resolution, same = _agree(resolutions)
    if not same:
        warnings.append(f"{where}: seed artifacts disagree on the resolution ({sorted(set(map(str, resolutions)))})")
    if resolution is None:
        resolution = row.resolution
        if resolution is None:
            warnings.append(f"{where}: no resolution in the artifact nor in the mapping")
    elif row.resolution is not None and resolution != row.resolution:
        warnings.append(f"{where}: artifact resolution {resolution} differs from the declared {row.resolution}")

    cells = []
    for col in spec.columns:
        key = row.keys.get(col.id, col.key)
        looks: list[Lookup] = [store.lookup(a, spec.file, key) for a in found]
        if col.fallback and col.id not in row.keys:
            looks = [
                store.lookup(a, spec.file, col.fallback) if lk.status == "no key" else lk for a, lk in zip(found, looks)
            ]
        ok = [lk.value for lk in looks if lk.status == "ok"]
        bad_looks = [lk for lk in looks if lk.status != "ok"]
        if spec.nan_is_empty and not ok and bad_looks and all(lk.status == "NaN" for lk in bad_looks):
            # an empty set (e.g. precision of a mask that marks nothing): the table's note says so
            cells.append(Cell("n/a", n_expected=len(row.artifacts)))
            continue
        if ok:
            if bad_looks:
                warnings.append(
                    f"{where}, {col.id}: {len(bad_looks)} seed(s) without a value ({bad_looks[0].message}); "
                    f"mean over {len(ok)}"
                )
            cells.append(Cell("ok", stats=aggregate(ok), n_expected=len(row.artifacts)))  # type: ignore[arg-type]
        else:
            warnings.append(f"{where}, {col.id}: {bad_looks[0].message}")
            cells.append(Cell(bad_looks[0].status, n_expected=len(row.artifacts)))
    return ResolvedRow(
        "measured",
        row.label,
        row.train,
        str(dataset),
        resolution,
        _source_text(spec, row),
        tuple(cells),
        row.artifacts,
        found,
        prov,
        row.reference,
    )


_ZERO_RATIOS = ("iou", "precision", "recall")


def _counts(row: ResolvedRow, store: ArtifactStore, file: str) -> dict[str, int] | None:
    """``motion_mask`` tp / fp / fn / pixels / n_images summed over the row's found artifacts (None: one lacks them)."""
    total = dict.fromkeys(("tp", "fp", "fn", "pixels", "n_images"), 0)
    for a in row.found:
        for k in total:
            look = store.lookup(a, file, f"motion_mask.{k}")
            if look.status != "ok" or look.value is None:
                return None
            total[k] += int(look.value)
    return total


def motion_zero_notes(table_rows: Sequence[ResolvedRow], spec: TableSpec, store: ArtifactStore) -> list[str]:
    """Why a motion-mask cell prints 0.000: from the row's pixel counts (``motion_mask.tp`` / ``fp`` / ``fn``).

    A ratio that prints 0.000 is a measured zero, not an empty set (that is NaN, printed n/a): IoU,
    precision and recall are 0 exactly when no marked pixel is truly moving (TP = 0) while the mask or
    the truth is not empty; a fraction prints 0.000 when under 0.05 % of the valid pixels (0: none).
    """
    notes = []
    ids = [c.id for c in spec.columns]
    for r in table_rows:
        if r.kind != "measured":
            continue
        zero = {
            cid: c.stats.mean
            for cid, c in zip(ids, r.cells)
            if c.status == "ok" and c.stats is not None and round(c.stats.mean, spec.decimals) == 0
        }
        if not zero:
            continue
        parts = []
        ratios = [c for c in zero if c in _ZERO_RATIOS]
        counts = _counts(r, store, spec.file) if ratios else None
        if counts is not None:
            tp = counts["tp"]
            why = (
                "no pixel M_flow marks is truly moving" if tp == 0 else f"TP = {tp} is under 0.05 % of the denominator"
            )
            seeds = f", summed over {len(r.found)} seeds" if len(r.found) > 1 else ""
            parts.append(
                f"{' / '.join(ratios)} 0.000 is a measured zero, not an empty set: {why} (TP = {tp}; FP = "
                f"{counts['fp']} marked pixels off the moving objects; FN = {counts['fn']} moving pixels not marked; "
                f"{counts['pixels']} valid pixels of {counts['n_images']} images{seeds})"
            )
        elif ratios:
            parts.append(f"{' / '.join(ratios)} 0.000 is a measured zero (the artifact holds no pixel counts)")
        if "pred_fraction" in zero:
            parts.append(
                "M_flow marks no valid pixel"
                if zero["pred_fraction"] == 0
                else "M_flow marks under 0.05 % of the valid pixels"
            )
        if "truth_fraction" in zero:
            parts.append(
                "no valid pixel of these images truly moves"
                if zero["truth_fraction"] == 0
                else "under 0.05 % of the valid pixels truly move"
            )
        notes.append(f"'{r.label}': " + "; ".join(parts) + ".")
    return notes


def _with_verdicts(rows: list[ResolvedRow], spec: TableSpec) -> tuple[list[ResolvedRow], list[str]]:
    by_label = {r.label: r for r in rows if r.kind == "measured"}
    out, notes = [], []
    refs: set[str] = set()
    unknown = False
    for r in rows:
        ref = by_label.get(r.reference) if r.reference else None
        if ref is None:
            out.append(r)
            continue
        refs.add(ref.label)
        cells = []
        for c, rc in zip(r.cells, ref.cells):
            if c.stats is not None and rc.stats is not None:
                v = compare(c.stats, rc.stats)
                unknown |= v.verdict == "unknown"
                c = dataclasses.replace(c, verdict=v)
            cells.append(c)
        out.append(dataclasses.replace(r, cells=tuple(cells)))
    for label in sorted(refs):
        notes.append(
            f"{WITHIN_MARK}: the gap to '{label}' is within the seed spread (|Δ mean| ≤ std + std of the two rows)."
        )
    if unknown:
        notes.append("Gaps to the reference row are not tested where a row has a single seed (no spread measured).")
    return out, notes


def with_blocks(rows: Sequence[ResolvedRow]) -> list[ResolvedRow]:
    """Rows with their comparison ``block``: which rows a best-per-column mark compares.

    Published rows: consecutive groups, each closed by the paper's own row (:data:`PAPER_ROW`), which
    is how the paper groups and bolds Table I (640x192 methods, then the high-resolution ones) and
    every other table (one group). Measured rows: one block per (dataset, resolution), so a synthetic
    row is never ranked against KITTI rows or rows of another size; a measured row without any value
    (not run) takes the block of its neighbours.
    """
    out, group = [], 0
    # A row without a single value (not run) compares nothing: it joins the block of the rows around it
    # (the previous measured row, else the next one) rather than splitting them with rules.
    keys = [
        None
        if (r.kind == "measured" and all(c.stats is None for c in r.cells))
        else f"measured:{r.dataset}@{r.resolution or '?'}"
        for r in rows
    ]
    measured = [i for i, r in enumerate(rows) if r.kind == "measured"]
    for i in measured:
        if keys[i] is None:
            before = [keys[j] for j in measured if j < i and keys[j] is not None]
            after = [keys[j] for j in measured if j > i and keys[j] is not None]
            keys[i] = (
                before[-1]
                if before
                else (after[0] if after else f"measured:{rows[i].dataset}@{rows[i].resolution or '?'}")
            )
    for i, r in enumerate(rows):
        if r.kind == "published":
            out.append(dataclasses.replace(r, block=f"published:{group}"))
            group += r.label == PAPER_ROW
        else:
            out.append(dataclasses.replace(r, block=keys[i]))
    return out


def resolve_tables(
    mapping: ReportMapping, store: ArtifactStore, published: dict[str, PublishedTable], warnings: list[str]
) -> list[ResolvedTable]:
    """Every table that has published rows or declared measured rows, in report order.

    Args:
        mapping: the declared measured rows.
        store: the artifacts.
        published: the paper's tables (:func:`umdepth.reporting.published.load_published`).
        warnings: appended with everything missing, unreadable or inconsistent.
    """
    tables = []
    for tid in TABLE_ORDER:
        spec = TABLES[tid]
        declared = [r for r in mapping.rows if r.table == tid]
        rows: list[ResolvedRow] = (
            _published_rows(published[tid], spec) if (spec.has_published and tid in published) else []
        )
        rows.extend(_measured_row(spec, r, store, warnings) for r in declared)
        if not rows:
            continue
        rows, notes = _with_verdicts(rows, spec)
        rows = with_blocks(rows)
        if tid == "motion":
            notes = [*notes, *motion_zero_notes(rows, spec, store)]
        if spec.note:
            notes = [spec.note, *notes]
        measured = [r for r in rows if r.kind == "measured"]
        datasets = sorted({r.dataset for r in measured})
        if len(datasets) > 1:
            warnings.append(
                f"Table {tid}: measured rows on {len(datasets)} datasets ({', '.join(datasets)}); "
                "every row names its own"
            )
        profiles = sorted({str(p["profile"]) for r in measured for p in r.provenance if "profile" in p})
        if len(profiles) > 1:
            warnings.append(f"Table {tid}: measured rows come from several profiles ({', '.join(profiles)})")
        published_data = sorted({r.dataset for r in rows if r.kind == "published"})
        if measured and published_data and any(d not in published_data for d in datasets):
            notes.insert(
                0,
                f"Published rows are the paper's numbers on {', '.join(published_data)}; "
                "measured rows are ours on the dataset each row names — "
                "compare them only where the datasets match.",
            )
        tables.append(ResolvedTable(spec, tuple(rows), tuple(notes)))
    return tables
