"""Start-up cost of one DVC stage: the interpreter, the imports of the stage's code, one MLflow run.

Every stage of ``dvc.yaml`` is its own ``python -m pipelines.<entry>`` process (DVC caches per stage), so
each pays the interpreter start, its imports (torch for most) and, when tracking is on, the MLflow import and
one run written to the local sqlite store. Each variant is a fresh subprocess, timed from spawn to exit:

- ``python``: the bare interpreter (``python -c pass``);
- ``imports``: every module of ours the stage's entry imports (:func:`umdepth.stages.graph.closure`),
  with the third-party libraries they pull in;
- ``imports + mlflow run``: the same, then :func:`umdepth.tracking.start_run` of the stage on a fresh
  sqlite store in a temporary folder (the first run of a store also creates its schema: ``warmup`` absorbs it
  only in-process, so the store is created once in ``setup``).

The graph's start-up share is these times x the number of stages over the graph's wall time
(docs/performance.md).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.harness import Case, Variant

ENTRIES = ("pipelines.prepare_kitti_raw", "pipelines.train_teacher", "pipelines.evaluate", "pipelines.report")
_ROOT = Path(__file__).resolve().parents[1]


def _imports(entry: str) -> list[str]:
    from umdepth.stages.graph import EXCLUDED, closure

    return sorted(closure(entry, EXCLUDED.get(entry, {})))


def _script(entry: str, mlflow: bool) -> str:
    lines = ["import importlib", f"for m in {_imports(entry)!r}: importlib.import_module(m)"]
    if mlflow:
        lines += [
            "from umdepth.config.tracking import TrackingConfig",
            "from umdepth.tracking import start_run",
            "with start_run(TrackingConfig(), stage='bench', params={'a': 1}) as t: t.log_metrics({'x': 1.0})",
        ]
    return "\n".join(lines)


def _spawn(code: str, env: dict[str, str]) -> None:
    subprocess.run([sys.executable, "-c", code], check=True, cwd=env.get("UMDEPTH_REPO_ROOT", _ROOT), env=env)


def _store() -> dict[str, str]:
    """A fresh repository folder with an MLflow store created once (its schema migration is not per stage)."""
    folder = Path(tempfile.mkdtemp(prefix="umdepth-startup-"))
    (folder / ".dvc").mkdir()
    env = {**os.environ, "UMDEPTH_REPO_ROOT": str(folder), "PYTHONPATH": str(_ROOT)}
    env.pop("MLFLOW_TRACKING_URI", None)
    _spawn(_script("pipelines.report", mlflow=True), env)
    return env


def _case(entry: str, repeats: int) -> Case:
    env = {**os.environ, "PYTHONPATH": str(_ROOT)}
    return Case(
        name=f"start-up of {entry.split('.')[-1]}",
        variants=[
            Variant("python", lambda _: _spawn("pass", env)),
            Variant("imports", lambda _: _spawn(_script(entry, mlflow=False), env)),
            Variant("imports + mlflow run", lambda e: _spawn(_script(entry, mlflow=True), e), setup=_store),
        ],
        repeats=repeats,
        warmup=1,
        info={"entry": entry, "modules": len(_imports(entry))},
    )


def cases(quick: bool) -> list[Case]:
    if quick:
        return [_case("pipelines.report", repeats=1)]
    return [_case(entry, repeats=5) for entry in ENTRIES]
