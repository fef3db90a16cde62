"""The paper's published numbers (Tables I–IV), read from ``published_tables.yaml`` — typed there once.

The YAML ships inside the package and is found with :mod:`importlib.resources`, so an installed
wheel reads it as well as a source checkout. :func:`check_against_paper` compares every row with the
paper's LaTeX source (method, training flags, resolution, each value as printed); the test suite runs
it on ``shared/paper/um-depth.tex``.
"""

from __future__ import annotations

import importlib.resources
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from umdepth.reporting.paper_tex import LatexTableError, TexTable, find_tables

__all__ = [
    "PUBLISHED_RESOURCE",
    "PublishedError",
    "PublishedRow",
    "PublishedTable",
    "load_published",
    "check_against_paper",
    "ROMAN",
]

PUBLISHED_RESOURCE = "published_tables.yaml"
ROMAN = ("I", "II", "III", "IV", "V", "VI", "VII", "VIII")
_NUMBER = re.compile(r"^-?\d+(\.\d+)?$")


class PublishedError(ValueError):
    """``published_tables.yaml`` is malformed (the message names the table / row / key)."""


@dataclass(frozen=True)
class PublishedRow:
    """One published row. ``values`` are the printed strings (None: the paper prints "-")."""

    method: str
    train: str
    data: str
    resolution: str | None
    values: tuple[str | None, ...]
    source: str
    display: str | None = None

    @property
    def name(self) -> str:
        """How our report names the row (``display`` or the printed method)."""
        return self.display or self.method

    def value(self, i: int) -> float | None:
        v = self.values[i]
        return None if v is None else float(v)


@dataclass(frozen=True)
class PublishedTable:
    id: str
    label: str
    title: str
    columns: tuple[str, ...]
    rows: tuple[PublishedRow, ...]
    resolution_source: str | None = None


def _req(d: dict[str, Any], key: str, where: str, kind: type | tuple[type, ...] = str) -> Any:
    if key not in d:
        raise PublishedError(f"{where}: missing key '{key}'")
    if not isinstance(d[key], kind):
        raise PublishedError(f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, got {d[key]!r}")
    return d[key]


def _parse(data: Any, origin: str) -> dict[str, PublishedTable]:
    if not isinstance(data, dict) or not isinstance(data.get("tables"), list):
        raise PublishedError(f"{origin}: expected a mapping with a list 'tables'")
    out: dict[str, PublishedTable] = {}
    for ti, t in enumerate(data["tables"]):
        where = f"{origin}: tables[{ti}]"
        if not isinstance(t, dict):
            raise PublishedError(f"{where}: expected a mapping")
        tid = _req(t, "id", where)
        columns = tuple(_req(t, "columns", where, list))
        rows = []
        for ri, r in enumerate(_req(t, "rows", where, list)):
            rw = f"{where} (Table {tid}).rows[{ri}]"
            if not isinstance(r, dict):
                raise PublishedError(f"{rw}: expected a mapping")
            values = _req(r, "values", rw, list)
            if len(values) != len(columns):
                raise PublishedError(f"{rw}: {len(values)} values for {len(columns)} columns {list(columns)}")
            for v in values:
                if v is not None and not (isinstance(v, str) and _NUMBER.match(v)):
                    raise PublishedError(
                        f'{rw}.values: expected numbers as printed, in quotes ("0.089"), or null, got {v!r}'
                    )
            res = r.get("resolution")
            if res is not None and not re.match(r"^\d+x\d+$", str(res)):
                raise PublishedError(f"{rw}.resolution: expected WxH (e.g. 640x192) or null, got {res!r}")
            rows.append(
                PublishedRow(
                    _req(r, "method", rw),
                    str(r.get("train", "")),
                    _req(r, "data", rw),
                    res,
                    tuple(values),
                    _req(r, "source", rw),
                    r.get("display"),
                )
            )
        out[tid] = PublishedTable(
            tid, _req(t, "label", where), _req(t, "title", where), columns, tuple(rows), t.get("resolution_source")
        )
    return out


def load_published(path: str | os.PathLike[str] | None = None) -> dict[str, PublishedTable]:
    """The published tables by id (``"I"`` … ``"IV"``), from the packaged YAML or from ``path``.

    Raises:
        PublishedError: the YAML is malformed (which table, row, key).
    """
    if path is None:
        text = importlib.resources.files("umdepth.reporting").joinpath(PUBLISHED_RESOURCE).read_text(encoding="utf-8")
        origin = f"umdepth/reporting/{PUBLISHED_RESOURCE}"
    else:
        text, origin = Path(path).read_text(encoding="utf-8"), str(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise PublishedError(f"{origin}: not valid YAML ({exc})") from None
    return _parse(data, origin)


def _flags_from_cells(cells: tuple[str, ...], names: tuple[str, ...]) -> str:
    return " ".join(n for n, c in zip(names, cells) if c == "•")


def _is_value(cell: str) -> bool:
    return cell == "-" or bool(_NUMBER.match(cell))


def _check_table(table: PublishedTable, tex_table: TexTable) -> list[str]:
    errors: list[str] = []
    ncol = len(table.columns)
    header = tex_table.rows[0].cells if tex_table.rows else ()
    flag_names = tuple(c for c in header if c in ("M", "S", "F"))
    res_col = next((i for i, c in enumerate(header) if c.replace(" ", "") in ("W×H", "WxH")), None)
    data_rows = [r for r in tex_table.rows if len(r.cells) >= ncol + 1 and all(_is_value(c) for c in r.cells[-ncol:])]
    where = f"Table {table.id} ({table.label})"
    if len(data_rows) != len(table.rows):
        errors.append(f"{where}: the paper has {len(data_rows)} data rows, the YAML {len(table.rows)}")
    for k, (ours, tex) in enumerate(zip(table.rows, data_rows)):
        rw = f"{where} row {k + 1}"
        if tex.width != tex_table.n_columns:
            errors.append(f"{rw}: the paper's row has {tex.width} cells for {tex_table.n_columns} columns")
        if ours.method != tex.cells[0]:
            errors.append(f"{rw}: method {ours.method!r} but the paper prints {tex.cells[0]!r}")
        if not ours.source.startswith(f"Table {table.id}, row '{ours.method}'"):
            errors.append(f"{rw}: source {ours.source!r} should start with \"Table {table.id}, row '{ours.method}'\"")
        if flag_names:
            flags = _flags_from_cells(tex.cells[1 : 1 + len(flag_names)], flag_names)
            if flags != ours.train:
                errors.append(f"{rw} ({ours.method}): train flags {ours.train!r} but the paper marks {flags!r}")
        if res_col is not None:
            printed = tex.cells[res_col].replace("×", "x").replace(" ", "")
            if printed != ours.resolution:
                errors.append(f"{rw} ({ours.method}): resolution {ours.resolution!r} but the paper prints {printed!r}")
        for col, mine, theirs in zip(table.columns, ours.values, tex.cells[-ncol:]):
            printed_value = None if theirs == "-" else theirs
            if mine != printed_value:
                errors.append(f"{rw} ({ours.method}) {col}: YAML {mine!r} but the paper prints {theirs!r}")
    return errors


def check_against_paper(tex: str, published: dict[str, PublishedTable] | None = None) -> list[str]:
    """Every difference between the published YAML and the paper's LaTeX source (empty: identical).

    Checks, per table: the ``\\label`` exists and is the N-th table environment (N = the roman id);
    the number of data rows; per row (in order): method, M/S/F flags, W×H, every value as printed,
    and that ``source`` names the table and the row. Tables without a W×H column must quote the
    sentence that states their resolution (``resolution_source``), which must occur in the text.
    """
    published = published if published is not None else load_published()
    try:
        tables = find_tables(tex)
    except LatexTableError as exc:
        return [f"paper: {exc}"]
    by_label = {t.label: t for t in tables}
    errors: list[str] = []
    for tid, table in published.items():
        tex_table = by_label.get(table.label)
        if tex_table is None:
            errors.append(f"Table {tid}: no table labelled {table.label!r} in the paper (labels: {list(by_label)})")
            continue
        if tid not in ROMAN or ROMAN.index(tid) + 1 != tex_table.ordinal:
            errors.append(f"Table {tid}: {table.label!r} is table number {tex_table.ordinal} in the paper's source")
        errors.extend(_check_table(table, tex_table))
        if table.resolution_source is not None and table.resolution_source not in tex:
            errors.append(f"Table {tid}: resolution_source {table.resolution_source!r} does not occur in the paper")
    return errors
