"""Where the repository (the DVC root) is, independent of the working directory.

DVC runs queued/temporary experiments in copies of the workspace under ``<repo>/.dvc/tmp/exps/``;
anything meant to outlive the run (the MLflow store, shared caches) must be resolved against the
*parent* repository, never against the copy or the current directory. DVC exports ``DVC_ROOT`` to
stage commands (for queued runs it points at the parent repo); outside DVC we walk up to the
nearest folder holding ``.dvc/`` and step out of any ``.dvc/tmp`` copy.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["repo_root"]


def _outermost(path: Path) -> Path:
    # A temporary executor copy lives at <repo>/.dvc/tmp/exps/<...>: climb out of it.
    parts = path.parts
    for i in range(len(parts) - 2):
        if parts[i] == ".dvc" and parts[i + 1] == "tmp":
            return Path(*parts[:i])
    return path


def repo_root(start: str | os.PathLike[str] | None = None) -> Path:
    """The DVC root of the repository that owns ``start`` (default: the working directory).

    Order: ``UMDEPTH_REPO_ROOT``, then ``DVC_ROOT`` (set by DVC for stage commands), then the
    nearest ancestor holding ``.dvc/``, then the nearest holding ``.git``, then ``start`` itself.
    """
    for var in ("UMDEPTH_REPO_ROOT", "DVC_ROOT"):
        if os.environ.get(var):
            return _outermost(Path(os.environ[var]).resolve())
    here = Path(start or os.getcwd()).resolve()
    for marker in (".dvc", ".git"):
        for candidate in (here, *here.parents):
            if (candidate / marker).is_dir():
                return _outermost(candidate)
    return here
