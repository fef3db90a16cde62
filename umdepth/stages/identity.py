"""What a training run *is*, beyond its params: the code it ran and the data it read.

A checkpoint is resumed only when the run that wrote it had the same identity as the run now
starting: the same params hash, the same content of every source file of ours the run imported,
and the same content of every data folder it reads (the prepare stage's folder, the flow cache).
Otherwise the run starts over and says why (:func:`identity_changes`). Without the code and data
digests, a stage that DVC re-runs because a loss or an image changed would find its old final
checkpoint, train zero steps and hand the old weights back as a new result.

On real data the prepare folder holds the manifest, the split files and the exported ground truth,
not the dataset itself (``dataset_root`` points elsewhere), so the digest covers what the prepare
stage derived from the dataset, not the raw images.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["code_digests", "tree_digest", "run_identity", "identity_changes"]

#: Top-level folders of the repository whose modules are "our code" (the library and the stage entries).
_OWN_PACKAGES = ("umdepth", "pipelines")


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def code_digests(modules: Mapping[str, Any] | None = None) -> dict[str, str]:
    """SHA-256 of the source of every module of ours that is imported: ``{"umdepth/losses/photometric.py": hex}``.

    The imported modules are exactly the code a run can have executed (the import graph, not a list
    kept by hand). Paths are relative to the folder holding the ``umdepth`` package, so a copy of
    the repository (``dvc exp run --temp``) has the same identity as the original.

    Args:
        modules: a ``sys.modules``-like mapping (default: ``sys.modules``).
    """
    import umdepth

    root = Path(umdepth.__file__).resolve().parent.parent
    out: dict[str, str] = {}
    for module in list((modules if modules is not None else sys.modules).values()):
        file = getattr(module, "__file__", None)
        if not file or not str(file).endswith(".py"):
            continue
        path = Path(file).resolve()
        try:
            rel = path.relative_to(root)
        except ValueError:
            continue
        if rel.parts[0] in _OWN_PACKAGES and path.is_file():
            out[rel.as_posix()] = _file_sha256(path)
    return dict(sorted(out.items()))


def tree_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 over the relative paths and contents of every file under ``path`` (or of one file).

    Raises:
        FileNotFoundError: ``path`` does not exist.
    """
    p = Path(path)
    if p.is_file():
        return _file_sha256(p)
    if not p.is_dir():
        raise FileNotFoundError(f"{p}: a data folder of this run does not exist (run its prepare stage first)")
    h = hashlib.sha256()
    for f in sorted(q for q in p.rglob("*") if q.is_file()):
        h.update(f.relative_to(p).as_posix().encode() + b"\0" + bytes.fromhex(_file_sha256(f)))
    return h.hexdigest()


def run_identity(
    data: Mapping[str, str | os.PathLike[str]], modules: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """``{"code": {file: sha}, "data": {name: sha}}`` of a run that reads the folders ``data`` (name -> path)."""
    return {"code": code_digests(modules), "data": {str(k): tree_digest(v) for k, v in sorted(data.items())}}


def _folders(files: list[str]) -> str:
    """``umdepth/losses (photometric.py), umdepth/models (bins.py, student.py)``."""
    by_dir: dict[str, list[str]] = {}
    for f in files:
        d, _, name = f.rpartition("/")
        by_dir.setdefault(d, []).append(name)
    return ", ".join(f"{d} ({', '.join(sorted(n))})" for d, n in sorted(by_dir.items()))


def identity_changes(old: Mapping[str, Any] | None, new: Mapping[str, Any]) -> list[str]:
    """Why a checkpoint of identity ``old`` must not be resumed by a run of identity ``new`` (empty: it may).

    Code is compared on the files the old run imported: a file it never imported cannot have shaped
    its weights. A checkpoint without an identity (written before identities were recorded) never matches.
    """
    if not old:
        return ["the checkpoint records no code or data identity"]
    reasons = []
    old_code, new_code = dict(old.get("code") or {}), dict(new.get("code") or {})
    changed = [f for f, sha in old_code.items() if f in new_code and new_code[f] != sha]
    missing = [f for f in old_code if f not in new_code]
    if changed:
        reasons.append(f"code changed since the checkpoint: {_folders(changed)}")
    if missing:
        # Not imported now: either removed, or imported later in the run; compare its file on disk.
        import umdepth

        root = Path(umdepth.__file__).resolve().parent.parent
        gone = [f for f in missing if not (root / f).is_file() or _file_sha256(root / f) != old_code[f]]
        if gone:
            reasons.append(f"code changed since the checkpoint: {_folders(gone)}")
    old_data, new_data = dict(old.get("data") or {}), dict(new.get("data") or {})
    for name in sorted(set(old_data) | set(new_data)):
        if old_data.get(name) != new_data.get(name):
            reasons.append(f"data changed since the checkpoint: {name}")
    return reasons
