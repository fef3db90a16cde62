"""``metrics.json``: the report's headline numbers, one small numeric file for ``dvc metrics`` / ``dvc exp show``.

Layout (keys are the report's model names, the ``evaluate/<model>`` folder of each row)::

    {
      "kitti":      {"<model>": {"mean": {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1"},
                                 "seed0": {...}, "seed1": {...}}},          # Table I
      "cityscapes": {"<model>": {...}},                                      # Table II, the same keys
      "odometry":   {"<model>": {"mean": {"09": {"t_err", "r_err", "ate"}, "10": {...}}}},   # Table III
      "ablations":  {"<model>": {...}}                                       # Table IV, the full model included
    }

``t_err`` is the translational error (%), ``r_err`` the rotational error (deg / 100 m) and ``ate``
the absolute trajectory error (m), keyed by sequence as ``odometry.json`` holds them.
"""

from __future__ import annotations

import os
from typing import Any

from umdepth.atomic import write_json
from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.mapping import TABLES, MeasuredRow, ReportMapping
from umdepth.reporting.seeds import aggregate

__all__ = ["HEADLINE_FILE", "GROUPS", "DEPTH_KEYS", "ODOMETRY_KEYS", "headline_metrics", "write_headline_metrics"]

HEADLINE_FILE = "metrics.json"
#: report table -> top-level key of metrics.json
GROUPS = {"I": "kitti", "II": "cityscapes", "III": "odometry", "IV": "ablations"}
DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1")
ODOMETRY_KEYS = ("t_err", "r_err", "ate")
_SEQUENCES = ("09", "10")


def _metric_keys(row: MeasuredRow) -> list[tuple[tuple[str, ...], str]]:
    """(place in the row's entry, dotted artifact key) of every headline number of ``row``."""
    spec = TABLES[row.table]
    if row.table == "III":
        ids = [f"{seq}.{k}" for seq in _SEQUENCES for k in ODOMETRY_KEYS]
    else:
        ids = list(DEPTH_KEYS)
    columns = {c.id: c.key for c in spec.columns}
    # Table IV prints no a1 column: its artifact key is the metric's own name, as in metrics.json.
    return [(tuple(i.split(".")), row.keys.get(i, columns.get(i, i))) for i in ids]


def _put(entry: dict[str, Any], place: tuple[str, ...], value: float) -> None:
    for part in place[:-1]:
        entry = entry.setdefault(part, {})
    entry[place[-1]] = value


def _row_entry(row: MeasuredRow, store: ArtifactStore) -> dict[str, Any] | None:
    file = TABLES[row.table].file
    found = [
        (a, s)
        for a, s in zip(row.artifacts, row.seeds or (None,) * len(row.artifacts))
        if store.load(a, file)[0] == "ok"
    ]
    if not found:
        return None
    mean: dict[str, Any] = {}
    seeds: dict[str, dict[str, Any]] = {}
    for place, key in _metric_keys(row):
        values = []
        for artifact, seed in found:
            look = store.lookup(artifact, file, key)
            if look.status != "ok" or look.value is None:
                continue
            values.append(look.value)
            if seed is not None:
                _put(seeds.setdefault(f"seed{seed}", {}), place, look.value)
        if values:
            _put(mean, place, aggregate(values).mean)
    if not mean:
        return None
    entry: dict[str, Any] = {"mean": mean}
    if len(found) >= 2:
        entry.update(sorted(seeds.items()))
    return entry


def headline_metrics(mapping: ReportMapping, store: ArtifactStore) -> dict[str, dict[str, Any]]:
    """The headline numbers of the Table I-IV rows of ``mapping`` (layout: the module docstring).

    ``mean`` is the mean over the row's seeds that hold the number (the value the tables print, at
    full precision). A row gets its per-seed entries (``seed<k>``: that seed's own numbers) only when
    two or more of its seed artifacts exist: with one seed the mean *is* that seed, and a copy would
    only double the columns of ``dvc exp show``. Every leaf is a float (DVC makes each leaf a metric
    column): a number an artifact lacks (missing key, null / NaN) is left out, and so is a row whose
    artifacts are all missing (the report's warnings name them). A model that two rows of one table
    read is keyed by the second row's label.
    """
    out: dict[str, dict[str, Any]] = {group: {} for group in GROUPS.values()}
    for row in mapping.rows:
        group = GROUPS.get(row.table)
        if group is None:
            continue
        entry = _row_entry(row, store)
        if entry is None:
            continue
        key = row.model if row.model not in out[group] else row.label
        out[group][key] = entry
    return out


def write_headline_metrics(path: str | os.PathLike[str], headline: dict[str, dict[str, Any]]) -> None:
    """Write :func:`headline_metrics` to ``path`` atomically (sorted keys: the same numbers, the same bytes)."""
    write_json(path, headline)
