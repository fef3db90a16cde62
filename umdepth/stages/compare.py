"""``umdepth compare``: evaluated rows side by side, from the DVC metrics JSONs or from MLflow.

One line per evaluated artifact (``<model>`` or ``<model>@seed<k>``) with its profile, seed, dataset,
resolution and the chosen metrics; ``--aggregate`` adds one mean ± std line per model over its seeds.
Rows default to Table IV (the ablation rows of the ``report`` section, the full model last, as in the
report); filters: ``--profile``, ``--seed``, ``--model``. Output: an aligned terminal table or CSV.

Sources:

- ``artifacts`` (default): ``artifacts/evaluate/*/metrics.json`` of the workspace (what ``dvc
  metrics show`` reads);
- ``mlflow``: the newest finished ``evaluate@...`` run per artifact (and profile) in the tracking
  store, which also holds the runs of queued / earlier experiments (``dvc exp``): ``--profile``
  then tells them apart.
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "CompareRow",
    "DEFAULT_METRICS",
    "UnknownMetricError",
    "check_metrics",
    "rows_from_artifacts",
    "rows_from_mlflow",
    "select_rows",
    "aggregate_rows",
    "render_table",
    "render_csv",
    "split_artifact",
]

DEFAULT_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1")


class UnknownMetricError(ValueError):
    """A metric asked for is held by none of the rows (a typo, or a metric of another kind of model)."""


@dataclass(frozen=True)
class CompareRow:
    """One evaluated artifact."""

    model: str
    seed: int | None
    profile: str
    dataset: str
    resolution: str
    metrics: dict[str, float] = field(default_factory=dict)
    source: str = ""
    n_seeds: int = 1
    std: dict[str, float] = field(default_factory=dict)

    @property
    def artifact(self) -> str:
        return self.model if self.seed is None else f"{self.model}@seed{self.seed}"


def split_artifact(name: str) -> tuple[str, int | None]:
    """``"student@seed2"`` -> ``("student", 2)``; ``"teacher"`` -> ``("teacher", None)``."""
    base, sep, tail = name.rpartition("@seed")
    if sep and tail.isdigit():
        return base, int(tail)
    return name, None


def _flat_metrics(data: dict[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in data.items():
        if isinstance(v, bool):
            continue
        if isinstance(v, (int, float)) and math.isfinite(float(v)):
            out[k] = float(v)
        elif isinstance(v, dict) and k in ("uncertainty", "regions"):
            for k2, v2 in v.items():
                if isinstance(v2, dict):
                    if isinstance(v2.get("abs_rel"), (int, float)):
                        out[f"{k}/{k2}/abs_rel"] = float(v2["abs_rel"])
                elif isinstance(v2, (int, float)):
                    out[f"{k}/{k2}"] = float(v2)
        elif isinstance(v, dict) and "t_err" in v:  # odometry.json: one entry per sequence
            for k2 in ("t_err", "r_err", "ate"):
                if isinstance(v.get(k2), (int, float)):
                    out[f"{k}/{k2}"] = float(v[k2])
    return out


def _resolution(value: Any) -> str:
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return f"{value[0]}x{value[1]}"
    return str(value or "")


def rows_from_artifacts(artifacts: str | Path = "artifacts") -> list[CompareRow]:
    """Every ``evaluate/<artifact>/{metrics,odometry}.json`` under ``artifacts``."""
    root = Path(artifacts) / "evaluate"
    rows = []
    for d in sorted(p for p in root.glob("*") if p.is_dir()) if root.is_dir() else []:
        for file in ("metrics.json", "odometry.json"):
            path = d / file
            if not path.is_file():
                continue
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                continue
            model, seed = split_artifact(d.name)
            rows.append(
                CompareRow(
                    model,
                    seed,
                    str(data.get("profile", "")),
                    str(data.get("dataset", "")),
                    _resolution(data.get("resolution")),
                    _flat_metrics(data),
                    str(path),
                )
            )
    return rows


def rows_from_mlflow(tracking: Any, *, profile: str | None = None) -> list[CompareRow]:
    """The newest finished ``evaluate@`` run per (artifact, profile) of the tracking store."""
    from umdepth.tracking import find_experiment, mlflow_client, tracking_uri

    client = mlflow_client(tracking)
    exp_id, _ = find_experiment(client, tracking.experiment, tracking_uri(tracking))  # a copied store: its own
    if exp_id is None:
        return []
    query = "tags.`umdepth.stage` LIKE 'evaluate@%' and attributes.status = 'FINISHED'"
    if profile:
        query += f" and tags.`umdepth.profile` = '{profile}'"
    seen: set[tuple[str, str]] = set()
    rows = []
    for run in client.search_runs([exp_id], query, order_by=["attributes.start_time DESC"], max_results=5000):
        tags = run.data.tags
        artifact = tags.get("umdepth.artifact") or tags["umdepth.stage"].split("@", 1)[1]
        key = (artifact, tags.get("umdepth.profile", ""))
        if key in seen:
            continue
        seen.add(key)
        model, seed = split_artifact(artifact)
        metrics = {k: float(v) for k, v in run.data.metrics.items() if math.isfinite(v)}
        rows.append(
            CompareRow(
                model,
                seed,
                tags.get("umdepth.profile", ""),
                tags.get("umdepth.dataset", ""),
                tags.get("umdepth.resolution", ""),
                metrics,
                f"mlflow run {run.info.run_id}",
            )
        )
    return sorted(rows, key=lambda r: (r.model, -1 if r.seed is None else r.seed))


def select_rows(
    rows: Iterable[CompareRow],
    *,
    models: Sequence[str] | None = None,
    profile: str | None = None,
    seeds: Sequence[int] | None = None,
) -> list[CompareRow]:
    """Filter (and order, by ``models``) the rows."""
    out = [r for r in rows if (profile is None or r.profile == profile) and (not seeds or r.seed in seeds)]
    if models:
        order = {m: i for i, m in enumerate(models)}
        out = sorted(
            (r for r in out if r.model in order), key=lambda r: (order[r.model], -1 if r.seed is None else r.seed)
        )
    return out


def aggregate_rows(rows: Sequence[CompareRow]) -> list[CompareRow]:
    """One row per (model, profile): the mean over seeds, ``std`` the sample std (n >= 2)."""
    groups: dict[tuple[str, str], list[CompareRow]] = {}
    for r in rows:
        groups.setdefault((r.model, r.profile), []).append(r)
    out = []
    for (model, profile), rs in groups.items():
        keys = sorted(set.intersection(*(set(r.metrics) for r in rs)))
        mean = {k: statistics.fmean(r.metrics[k] for r in rs) for k in keys}
        std = {k: statistics.stdev([r.metrics[k] for r in rs]) for k in keys} if len(rs) > 1 else {}
        out.append(
            CompareRow(model, None, profile, rs[0].dataset, rs[0].resolution, mean, "mean of seeds", len(rs), std)
        )
    return out


def check_metrics(rows: Sequence[CompareRow], metrics: Sequence[str]) -> None:
    """Refuse a metric none of ``rows`` has; one that only some rows have is shown as ``-`` for the others.

    Raises:
        UnknownMetricError: names the unknown metrics and lists those the rows hold.
    """
    available = sorted(set().union(*(r.metrics for r in rows)))
    unknown = [m for m in metrics if m not in available]
    if unknown:
        names = ", ".join(repr(m) for m in unknown)
        raise UnknownMetricError(
            f"unknown metric{'s' if len(unknown) > 1 else ''} {names} "
            f"(none of the {len(rows)} rows has {'them' if len(unknown) > 1 else 'it'}); "
            f"available: {', '.join(available) or 'none'}"
        )


def _value(r: CompareRow, key: str, decimals: int) -> str:
    if key not in r.metrics:
        return "-"
    s = f"{r.metrics[key]:.{decimals}f}"
    if key in r.std:
        s += f" ± {r.std[key]:.{decimals}f}"
    return s


def render_table(rows: Sequence[CompareRow], metrics: Sequence[str], *, decimals: int = 4) -> str:
    """An aligned plain-text table (numbers right-aligned)."""
    head = ["model", "seed", "profile", "dataset", "WxH", *metrics]
    body = [
        [
            r.model,
            "mean" if r.n_seeds > 1 else ("" if r.seed is None else str(r.seed)),
            r.profile,
            r.dataset,
            r.resolution,
            *(_value(r, m, decimals) for m in metrics),
        ]
        for r in rows
    ]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)] if body else [len(h) for h in head]
    n_text = 5

    def line(cells: Sequence[str]) -> str:
        return "  ".join(
            c.ljust(w) if i < n_text else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))
        ).rstrip()

    return "\n".join([line(head), line(["-" * w for w in widths]), *(line(b) for b in body)]) + "\n"


def render_csv(rows: Sequence[CompareRow], metrics: Sequence[str]) -> str:
    """CSV with full-precision values (``<metric>_std`` columns for aggregated rows)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "model",
            "seed",
            "n_seeds",
            "profile",
            "dataset",
            "resolution",
            *metrics,
            *(f"{m}_std" for m in metrics),
            "source",
        ]
    )
    for r in rows:
        w.writerow(
            [
                r.model,
                "" if r.seed is None else r.seed,
                r.n_seeds,
                r.profile,
                r.dataset,
                r.resolution,
                *(repr(r.metrics[m]) if m in r.metrics else "" for m in metrics),
                *(repr(r.std[m]) if m in r.std else "" for m in metrics),
                r.source,
            ]
        )
    return buf.getvalue()
