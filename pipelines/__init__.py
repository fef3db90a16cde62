"""The DVC stage entries (``python -m pipelines.<stage>``), one thin module per stage.

dvc.yaml's commands run ``python``: whichever one the shell finds first on PATH. Started from a shell
without the project's venv active (``.venv/bin/dvc repro`` alone does not put ``.venv/bin`` on PATH), that
is a Python without torch, and the stage would die deep in an import with a ``ModuleNotFoundError``.
This package is imported before any stage module, so it checks first and fails in one line that says
what to do. The check looks the packages up (``find_spec``) without importing them.
"""

import importlib.util
import sys

#: import names of the packages every stage needs (pyproject.toml's dependencies)
_REQUIRED = ("torch", "numpy", "yaml", "cv2", "mlflow")


def _missing(names: tuple[str, ...] = _REQUIRED) -> list[str]:
    out = []
    for name in names:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            out.append(name)
    return out


_absent = _missing()
if _absent:
    print(
        f"pipelines: this Python ({sys.executable}) does not have umdepth's packages ({', '.join(_absent)} not found); "
        "run the stage from the project's venv: source .venv/bin/activate, or make setup",
        file=sys.stderr,
        flush=True,
    )
    raise SystemExit(2)
