"""The manifest of a prepared dataset: what a prepare stage writes and every downstream stage reads.

Its own module so that the stages which only read prepared data depend on this file, not on the prepare
logic and the renderers behind it (:mod:`umdepth.data.prepare`): editing how a dataset is prepared re-runs
the prepare stages, and the stages below them re-run only where the prepared data changed.

``manifest.json`` holds only what the data is. The prepare run's timings and how much of the folder it
rendered (:data:`RUN_FIELDS`) stay out of it, so the same data gives the same file and the same DVC hash.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from umdepth.atomic import write_json

__all__ = ["MANIFEST", "MANIFEST_VERSION", "RUN_FIELDS", "PrepareError", "read_manifest", "write_manifest"]

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
#: what a prepare run reports about itself rather than about the data: (section or None for the top level, key)
RUN_FIELDS = (
    (None, "seconds"),
    ("gt", "seconds"),
    ("render", "frames_rendered"),
    ("render", "images_written"),
    ("render", "seconds"),
    ("render", "frames_per_s"),
)


class PrepareError(RuntimeError):
    """A dataset cannot be prepared (missing root, split naming a missing file, ...)."""


def read_manifest(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of a prepared dataset, with ``dataset_root`` resolved to an absolute path."""
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        raise PrepareError(f"{path}: not found (run the prepare stage first, e.g. `dvc repro {Path(out_dir).name}`)")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PrepareError(f"{path}: not valid JSON ({exc})") from None
    for key in ("dataset", "source", "dataset_root"):
        if key not in manifest:
            raise PrepareError(f"{path}: missing key {key!r}")
    root = Path(manifest["dataset_root"])
    manifest["dataset_root"] = str(root if root.is_absolute() else (Path(out_dir) / root).resolve())
    return manifest


def write_manifest(out_dir: str | os.PathLike[str], manifest: dict[str, Any]) -> None:
    """``<out_dir>/manifest.json``: ``manifest`` without :data:`RUN_FIELDS` (the same data gives the same file)."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in manifest.items()}
    for section, key in RUN_FIELDS:
        (data if section is None else data.get(section, {})).pop(key, None)
    write_json(Path(out_dir) / MANIFEST, data)
