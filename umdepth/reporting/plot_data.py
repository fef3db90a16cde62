"""The training curves as ``dvc plots`` data: one long-format CSV per chart, every run of a family in it.

DVC draws one chart per declared plot and, without ``x``/``y``, plots a file's last column against the row
number. The per-run ``train_log.csv`` files therefore do not make readable charts on their own: the
Monodepth2-like teacher's total loss (~0.05) and a UM-Depth student's (negative: eq. (16)'s log-variance
term) share no axis, and a seed or an ablation row is one more file. The report writes instead, from each
run's ``train_log.jsonl``:

- ``loss_<family>.csv``: the total training loss of every run of one model family (``teacher``: the
  Monodepth2-like runs; ``manydepth``: the ManyDepth-like baselines; ``umdepth``: the full student runs,
  every seed, KITTI Odometry and Cityscapes);
- ``loss_table_iv.csv``: the photometric term of the Table IV runs (the full student and every ablation
  row; their totals differ by the terms each row has, the photometric term is common to all);
- ``val_abs_rel.csv``: the validation Abs Rel of every run that validates.

Each holds ``run,step,value`` rows; ``dvc.yaml`` declares them with the ``by_run`` template
(``.dvc/plots/by_run.json``), which colours the lines by ``run``.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Iterator

from umdepth.atomic import write_text
from umdepth.reporting.artifacts import TRAIN_LOG, log_records

__all__ = ["PLOT_FILES", "run_logs", "curve_rows", "write_plot_data"]

#: chart file -> (family, the logged key it plots)
PLOT_FILES: dict[str, tuple[str, str]] = {
    "loss_teacher.csv": ("teacher", "loss/total"),
    "loss_manydepth.csv": ("manydepth", "loss/total"),
    "loss_umdepth.csv": ("umdepth", "loss/total"),
    "loss_table_iv.csv": ("table_iv", "loss/photometric"),
    "val_abs_rel.csv": ("validated", "val/abs_rel"),
}


def _seeded(folder: Path, name: str) -> Iterator[tuple[str, Path]]:
    for sub in sorted(folder.glob("seed*")):
        if sub.name[4:].isdigit():
            yield f"{name}@{sub.name}", sub / TRAIN_LOG


def run_logs(artifacts: Path) -> dict[str, list[tuple[str, Path]]]:
    """``{family: [(run, train_log.jsonl path), ...]}`` of the runs found under ``artifacts`` (layout of
    :mod:`umdepth.stages.runs`); ``validated`` lists every run."""
    fam: dict[str, list[tuple[str, Path]]] = {"teacher": [], "manydepth": [], "umdepth": [], "table_iv": []}
    fam["teacher"].append(("teacher", artifacts / "train_teacher" / TRAIN_LOG))
    students = list(_seeded(artifacts / "train_student", "student"))
    fam["umdepth"] += students
    fam["umdepth"] += [("odometry", artifacts / "train_odometry" / TRAIN_LOG)]
    fam["umdepth"] += [("cityscapes_student", artifacts / "train_cityscapes" / TRAIN_LOG)]
    for base in sorted(p for p in (artifacts / "train_baseline").glob("*") if p.is_dir()):
        fam.setdefault(base.name, []).extend(_seeded(base, base.name))
    for base in sorted(p for p in (artifacts / "train_cityscapes_baseline").glob("*") if p.is_dir()):
        fam.setdefault(base.name, []).append((f"cityscapes_{base.name}", base / TRAIN_LOG))
    fam["table_iv"] += students
    for row in sorted(p for p in (artifacts / "train_ablation").glob("*") if p.is_dir()):
        fam["table_iv"].extend(_seeded(row, f"ablation_{row.name}"))
    found = {k: [(run, path) for run, path in v if path.is_file()] for k, v in fam.items()}
    seen: dict[str, Path] = {}
    for runs in found.values():
        seen.update(runs)
    found["validated"] = sorted(seen.items())
    return found


def curve_rows(runs: list[tuple[str, Path]], key: str) -> list[tuple[str, int, float]]:
    """``(run, step, value)`` of ``key`` in each run's log, in step order; non-finite values left out."""
    out: list[tuple[str, int, float]] = []
    for run, path in runs:
        points = {}
        for rec in log_records(path):
            value = rec.get(key)
            if isinstance(value, (int, float)) and math.isfinite(value):
                points[rec["step"]] = float(value)  # a resumed run logs a step again: the last one wins
        out += [(run, step, points[step]) for step in sorted(points)]
    return out


def write_plot_data(artifacts: Path, out_dir: Path) -> dict[str, int]:
    """Write every file of :data:`PLOT_FILES` under ``out_dir``; returns the rows written per file.

    A chart whose family has no run yet gets a header-only file, so ``dvc plots`` finds every declared plot.
    """
    logs = run_logs(artifacts)
    counts: dict[str, int] = {}
    for name, (family, key) in PLOT_FILES.items():
        rows = curve_rows(logs.get(family, []), key)
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["run", "step", "value"])
        writer.writerows((run, step, repr(value)) for run, step, value in rows)
        write_text(out_dir / name, buf.getvalue())
        counts[name] = len(rows)
    return counts
