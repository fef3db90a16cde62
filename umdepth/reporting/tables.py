"""Render resolved tables as Markdown, LaTeX and CSV (pure text functions; no number is typed here).

Every table has the same frame: Method | Train | Data | W×H | metric columns | Source. Published
rows come first (as printed, source "published: Table N, row 'X'"), measured rows after them
(source "measured: evaluate/<model>/<file>"); the Data and W×H columns name every row's dataset and
resolution, so synthetic and real numbers are never mixed silently.

``tables.tex`` is a fragment to ``\\input`` into a document (booktabs, array, graphicx), sized so every
table fits a two-column article (:func:`render_latex`). It sets the best value of every ranked column in
bold, as the paper does, but only within comparable blocks (:func:`best_cells`): the published rows
of one paper group among themselves, measured rows among those of the same dataset and resolution.

The CSV is long-form (one line per table × row × column) with full-precision values, the seed
statistics and the verdict against the reference row: the machine-readable twin of the tables; the
claims of the paper follow, one line each (:mod:`umdepth.reporting.claims`).
"""

from __future__ import annotations

import csv
import io
import re
import unicodedata
from collections.abc import Mapping, Sequence

from umdepth.reporting.resolve import Cell, ResolvedRow, ResolvedTable

__all__ = [
    "render_markdown",
    "render_latex",
    "render_csv",
    "latex_escape",
    "latex_caption",
    "best_cells",
    "cell_value",
    "CSV_FIELDS",
    "SOURCE_WIDTH",
]

_FRAME_LEFT = ("Method", "Train", "Data", "W×H")
CSV_FIELDS = (
    "table",
    "row",
    "kind",
    "train",
    "dataset",
    "resolution",
    "column",
    "value",
    "std",
    "n_seeds",
    "n_expected",
    "display",
    "status",
    "reference",
    "gap_to_reference",
    "seed_spread",
    "within_seed_spread",
    "source",
    # the claims table's lines (table "claims", kind "claim": umdepth.reporting.claims); empty on the others
    "claim_id",
    "metric",
    "side_a",
    "side_b",
    "mean_a",
    "std_a",
    "n_a",
    "mean_b",
    "std_b",
    "n_b",
    "gap",
    "spread",
    "verdict",
)


def _res(r: ResolvedRow) -> str:
    return r.resolution.replace("x", "×") if r.resolution else ""


def _row_texts(table: ResolvedTable, r: ResolvedRow) -> list[str]:
    d = table.spec.decimals
    return [r.label, r.train, r.dataset, _res(r), *(c.text(d) for c in r.cells), r.source]


def _header(table: ResolvedTable) -> list[str]:
    return [*_FRAME_LEFT, *(c.header for c in table.spec.columns), "Source"]


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_markdown(
    tables: Sequence[ResolvedTable], warnings: Sequence[str] = (), preamble: str = "", sections: Sequence[str] = ()
) -> str:
    """All tables as one Markdown document (notes under each table, ``sections`` after them, warnings at the end)."""
    out: list[str] = []
    if preamble:
        out += [preamble.rstrip(), ""]
    for t in tables:
        head = _header(t)
        out += [f"## {t.spec.title}", ""]
        out.append("| " + " | ".join(_md_cell(h) for h in head) + " |")
        aligns = [":--", ":-:", ":--", ":-:", *(["--:"] * len(t.spec.columns)), ":--"]
        out.append("|" + "|".join(aligns) + "|")
        for r in t.rows:
            out.append("| " + " | ".join(_md_cell(x) for x in _row_texts(t, r)) + " |")
        if t.notes:
            out.append("")
            out += [f"- {n}" for n in t.notes]
        out.append("")
    for sec in sections:
        if sec:
            out += [sec.rstrip(), ""]
    out += ["## Warnings", ""]
    out += [f"- {w}" for w in warnings] if warnings else ["- none: every declared artifact was found."]
    return "\n".join(out) + "\n"


_LATEX_CHARS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "×": r"$\times$",
    "±": r"$\pm$",
    "†": r"$^{\dagger}$",
    "↓": r"$\downarrow$",
    "↑": r"$\uparrow$",
    "δ": r"$\delta$",
    "Δ": r"$\Delta$",
    "²": r"$^{2}$",
    "³": r"$^{3}$",
    "°": r"$^{\circ}$",
    "≤": r"$\le$",
    "•": r"$\bullet$",
    "—": "---",
    "–": "--",
    "<": r"$<$",
    ">": r"$>$",
    "≥": r"$\ge$",
    "σ": r"$\sigma$",
    "τ": r"$\tau$",
    "‖": r"$\|$",
    "|": r"$|$",
    "→": r"$\to$",
    "·": r"$\cdot$",
    "−": "-",
    "’": "'",
    "“": "``",
    "”": "''",
}


def _ascii_fallback(ch: str) -> str:
    # pdflatex stops at a Unicode character it has no definition for: keep the base letter ("é" -> "e"), else "?".
    base = unicodedata.normalize("NFKD", ch).encode("ascii", "ignore").decode("ascii")
    return "".join(_LATEX_CHARS.get(c, c) for c in base) or "?"


def latex_escape(text: str) -> str:
    """Text safe inside a LaTeX tabular cell (specials escaped, the symbols we print as math)."""
    out = "".join(_LATEX_CHARS.get(ch, ch if ch.isascii() else _ascii_fallback(ch)) for ch in text)
    # Adjacent math pieces ("$\\delta$$<$") merge into one: "$$" would open display math in TeX.
    return re.sub(r"(?<!\\)\$\$", "", out)


def cell_value(row: ResolvedRow, k: int, decimals: int) -> float | None:
    """The number a best-per-column comparison sees: the printed value (published), the mean at the
    table's displayed precision (measured), None for anything else (not run, "-", NaN)."""
    c = row.cells[k]
    if c.status == "published":
        try:
            return float(str(c.printed))
        except ValueError:
            return None
    if c.status == "ok" and c.stats is not None:
        return round(c.stats.mean, decimals)
    return None


def best_cells(table: ResolvedTable) -> set[tuple[int, int]]:
    """``(row index, column index)`` of the best value of every ranked column within each block.

    Blocks are :attr:`ResolvedRow.block` (:func:`umdepth.reporting.resolve.with_blocks`); lower is
    better unless the column says otherwise; ties (at the displayed precision) are all best; a block
    with fewer than two values in a column marks nothing there (no comparison was made).
    """
    blocks: dict[str, list[int]] = {}
    for i, r in enumerate(table.rows):
        blocks.setdefault(r.block or r.kind, []).append(i)
    best: set[tuple[int, int]] = set()
    for k, col in enumerate(table.spec.columns):
        if not col.ranked:
            continue
        for members in blocks.values():
            vals = [(i, v) for i in members if (v := cell_value(table.rows[i], k, table.spec.decimals)) is not None]
            if len(vals) < 2:
                continue
            target = min(v for _, v in vals) if col.lower_is_better else max(v for _, v in vals)
            best.update((i, k) for i, v in vals if v == target)
    return best


#: The Source column's width: it wraps there (at '/' and '_' too), so no path sticks out of the table.
SOURCE_WIDTH = "3.4cm"
_CAPTION_PREFIX = re.compile(r"^Table [IVXLC]+ — ")
# \umdepthfit{<tabular>}: the tabular at its natural size, or shrunk to the line width when wider,
# so every table fits a two-column page (a tabular that fits is never blown up).
_FIT_MACRO = (
    r"\makeatletter",
    r"\@ifundefined{umdepthfit}{%",
    r"\newsavebox{\umdepthfitbox}%",
    r"\newcommand{\umdepthfit}[1]{\sbox{\umdepthfitbox}{#1}%",
    r"\ifdim\wd\umdepthfitbox>\linewidth\resizebox{\linewidth}{!}{\usebox{\umdepthfitbox}}%",
    r"\else\usebox{\umdepthfitbox}\fi}}{}",
    r"\makeatother",
)


def latex_caption(title: str) -> str:
    """A table title as a LaTeX caption: without "Table I — " (LaTeX numbers its tables itself)."""
    return _CAPTION_PREFIX.sub("", title)


def _breakable(escaped: str) -> str:
    """Escaped text that may wrap after '/', '_' and '@' (artifact paths in the narrow Source column)."""
    return re.sub(r"(/|\\_|@)", r"\1\\allowbreak{}", escaped)


def render_latex(tables: Sequence[ResolvedTable], warnings: Sequence[str] = (), sections: Sequence[str] = ()) -> str:
    """All tables as LaTeX ``table*`` environments with booktabs rules; the best per column in bold.

    The text is a fragment, not a document: ``\\input{tables.tex}`` in the body of a document whose
    preamble loads booktabs, array and graphicx. Each table spans the full text width (``table*``),
    in ``\\scriptsize`` with 3 pt column gaps and a wrapping Source column (:data:`SOURCE_WIDTH`); one wider than the
    line is shrunk to it (``\\umdepthfit``, defined at the top), so all of them fit a two-column
    article with no overfull box. Captions drop the "Table I —" of the Markdown titles; labels are
    ``tab:umdepth_<id>``. Every character is plain LaTeX (specials escaped, symbols as math, ASCII).
    ``sections``: further LaTeX blocks placed after the tables (the claims table), in this same frame.
    """
    out = [
        "% Generated by `umdepth report build` from the artifacts listed in reports/README.md. Do not edit:",
        "% rebuild. A fragment to \\input{tables.tex} inside a document (it is not one itself); the preamble",
        "% needs \\usepackage{booktabs}, \\usepackage{array} and \\usepackage{graphicx}. Sized for a",
        "% \\documentclass[twocolumn]{article} page (reports/tables.pdf is such a document, when pdflatex is",
        "% installed). Bold: the best value of a column among comparable rows only (one paper group of",
        "% published rows; measured rows of one dataset and W x H).",
        *_FIT_MACRO,
    ]
    for t in tables:
        ncol = len(_header(t))
        spec = "llll" + "r" * len(t.spec.columns) + f">{{\\raggedright\\arraybackslash}}p{{{SOURCE_WIDTH}}}"
        bold = best_cells(t)
        out += [
            "",
            r"\begin{table*}[t]",
            r"\centering",
            r"\scriptsize",
            r"\setlength{\tabcolsep}{3pt}",
            f"\\caption{{{latex_escape(latex_caption(t.spec.title))}}}",
            f"\\label{{tab:umdepth_{t.spec.id}}}",
            f"\\umdepthfit{{\\begin{{tabular}}{{{spec}}}",
            r"\toprule",
        ]
        out.append(" & ".join(latex_escape(h) for h in _header(t)) + r" \\")
        out.append(r"\midrule")
        prev_block = None
        for i, r in enumerate(t.rows):
            if prev_block is not None and r.block != prev_block:
                out.append(r"\midrule")
            prev_block = r.block
            texts = [latex_escape(x) for x in _row_texts(t, r)]
            assert len(texts) == ncol  # one cell per column, by construction
            texts[-1] = _breakable(texts[-1])
            first = len(_FRAME_LEFT)
            for k in range(len(t.spec.columns)):
                if (i, k) in bold:
                    texts[first + k] = f"\\textbf{{{texts[first + k]}}}"
            out.append(" & ".join(texts) + r" \\")
        out += [r"\bottomrule", r"\end{tabular}}"]
        if t.notes:
            out.append(r"\par\smallskip{\raggedright")
            out += [f"{latex_escape(n)}\\par" for n in t.notes]
            out.append("}")
        out.append(r"\end{table*}")
    for sec in sections:
        if sec:
            out += ["", sec.rstrip()]
    if warnings:
        out += ["", "% Warnings of this build:"] + [f"% - {latex_escape(w).replace(chr(10), ' ')}" for w in warnings]
    return "\n".join(out) + "\n"


def _csv_value(c: Cell) -> tuple[str, str, str]:
    if c.status == "published":
        return str(c.printed), "", ""
    if c.stats is None:
        return "", "", ""
    return repr(c.stats.mean), "" if c.stats.std is None else repr(c.stats.std), str(c.stats.n)


def render_csv(tables: Sequence[ResolvedTable], extra_rows: Sequence[Mapping[str, str]] = ()) -> str:
    """Long-form CSV: one line per table × row × column (:data:`CSV_FIELDS`), then ``extra_rows`` (the claims)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n", restval="")
    w.writeheader()
    for t in tables:
        for r in t.rows:
            for col, c in zip(t.spec.columns, r.cells):
                value, std, n = _csv_value(c)
                v = c.verdict
                w.writerow(
                    {
                        "table": t.spec.id,
                        "row": r.label,
                        "kind": r.kind,
                        "train": r.train,
                        "dataset": r.dataset,
                        "resolution": r.resolution or "",
                        "column": col.id,
                        "value": value,
                        "std": std,
                        "n_seeds": n,
                        "n_expected": c.n_expected if r.kind == "measured" else "",
                        "display": c.text(t.spec.decimals),
                        "status": c.status,
                        "reference": r.reference or "",
                        "gap_to_reference": "" if v is None else repr(v.gap),
                        "seed_spread": "" if v is None or v.spread is None else repr(v.spread),
                        "within_seed_spread": "" if v is None else v.verdict,
                        "source": r.source,
                    }
                )
    for extra in extra_rows:
        w.writerow(extra)
    return buf.getvalue()
