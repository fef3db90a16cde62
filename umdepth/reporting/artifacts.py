"""Reading the artifacts a report is built from (schema: :mod:`umdepth.reporting.mapping`).

Nothing here raises on a missing or broken artifact: every lookup returns a status the tables show
(``not run``, ``no key``, ``NaN``, ``unreadable``), so a partial pipeline still yields a report.
Every file read is recorded with its SHA-256, for the run's README.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Literal

from umdepth.reporting.mapping import EVALUATE_DIR

__all__ = ["Status", "Lookup", "ArtifactStore", "normalise_resolution", "PROVENANCE_KEYS", "TRAIN_LOG", "log_records"]

#: A training run's log: one JSON object per logged step (``umdepth.stages.common.TrainLog``).
TRAIN_LOG = "train_log.jsonl"

Status = Literal["ok", "not run", "no key", "NaN", "unreadable"]
PROVENANCE_KEYS = ("dataset", "resolution", "profile", "seed", "params_hash", "git_commit")


@dataclass(frozen=True)
class Lookup:
    """One value looked up in one artifact: ``status``, ``value`` (when ok), the file and why not."""

    status: Status
    value: float | None
    path: Path
    message: str = ""


def normalise_resolution(value: Any) -> str | None:
    """``[w, h]``, ``(w, h)``, ``{"width", "height"}``, ``"WxH"`` or ``"W×H"`` → ``"WxH"``; else None."""
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(isinstance(v, int) for v in value):
        return f"{value[0]}x{value[1]}"
    if isinstance(value, dict) and isinstance(value.get("width"), int) and isinstance(value.get("height"), int):
        return f"{value['width']}x{value['height']}"
    if isinstance(value, str):
        m = re.fullmatch(r"\s*(\d+)\s*[x×]\s*(\d+)\s*", value)
        if m:
            return f"{m.group(1)}x{m.group(2)}"
    return None


class ArtifactStore:
    """JSON artifacts under ``root`` (the ``artifacts/`` folder), read once each and cached."""

    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root)
        self._cache: dict[Path, tuple[Status, dict[str, Any] | None, str]] = {}
        self.digests: dict[str, str] = {}

    def path(self, model: str, file: str) -> Path:
        """``<root>/evaluate/<model>/<file>``."""
        return self.root / EVALUATE_DIR / model / file

    def record(self, path: Path) -> None:
        """Remember that ``path`` was read (its SHA-256 goes into the README, under its path relative to the
        repository when it lies inside: the report reads the same wherever the checkout is)."""
        try:
            rel = str(Path(os.path.abspath(path)).relative_to(Path(os.path.abspath(self.root)).parent))
        except ValueError:
            rel = str(path)
        if rel not in self.digests and path.is_file():
            self.digests[rel] = hashlib.sha256(path.read_bytes()).hexdigest()

    def load_json(self, path: Path) -> tuple[Status, dict[str, Any] | None, str]:
        """(status, data, message) of a JSON object file; ``not run`` when it does not exist."""
        if path in self._cache:
            return self._cache[path]
        if not path.is_file():
            out: tuple[Status, dict[str, Any] | None, str] = ("not run", None, f"{path}: missing")
        else:
            self.record(path)
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                data, out = None, ("unreadable", None, f"{path}: not valid JSON ({exc})")
            else:
                out = (
                    ("ok", data, "")
                    if isinstance(data, dict)
                    else ("unreadable", None, f"{path}: expected a JSON object, got {type(data).__name__}")
                )
        self._cache[path] = out
        return out

    def load(self, model: str, file: str) -> tuple[Status, dict[str, Any] | None, str]:
        return self.load_json(self.path(model, file))

    def lookup(self, model: str, file: str, key: str) -> Lookup:
        """The number at dotted ``key`` of ``evaluate/<model>/<file>``.

        A key segment is first tried whole, so sequence ids such as ``"09"`` work as keys.
        """
        path = self.path(model, file)
        status, data, message = self.load(model, file)
        if status != "ok":
            return Lookup(status, None, path, message)
        node: Any = data
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return Lookup("no key", None, path, f"{path}: no key '{key}'")
            node = node[part]
        if node is None:
            return Lookup("NaN", None, path, f"{path}: '{key}' is null (NaN)")
        if isinstance(node, bool) or not isinstance(node, (int, float)):
            return Lookup("unreadable", None, path, f"{path}: '{key}' is not a number ({node!r})")
        if not math.isfinite(float(node)):
            return Lookup("NaN", None, path, f"{path}: '{key}' is not finite")
        return Lookup("ok", float(node), path)

    def provenance(self, model: str, file: str) -> dict[str, Any]:
        """The provenance keys the artifact carries (resolution normalised to ``WxH``)."""
        status, data, _ = self.load(model, file)
        if status != "ok" or data is None:
            return {}
        out = {k: data[k] for k in PROVENANCE_KEYS if k in data}
        if "resolution" in out:
            out["resolution"] = normalise_resolution(out["resolution"]) or str(out["resolution"])
        return out


def log_records(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """The records of a ``train_log.jsonl``: JSON objects with an int ``step``; other lines (one cut by a kill)
    are skipped."""
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("step"), int):
            yield rec
