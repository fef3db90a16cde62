"""Training checkpoints: one new file per save, written atomically, verified on load.

Layout: ``<dir>/step_000123.pt`` (the step = optimiser steps completed). A checkpoint is a plain
dict that ``torch.load(weights_only=True)`` reads (tensors, numbers, strings, lists, dicts):

=================  =========================================================================
``format_version`` :data:`FORMAT_VERSION`
``stage``          the pipeline stage that wrote it (``train_teacher``, ...)
``step, epoch``    optimiser steps completed; the epoch the next step belongs to
``total_steps``    length of the run
``model``          ``model.state_dict()``
``optimizer``      ``optimizer.state_dict()``; ``scheduler``: ``scheduler.state_dict()``
``rng``            :func:`umdepth.training.determinism.capture_rng` (of process 0 under torchrun)
``rng_ranks``      under torchrun only: the ``capture_rng`` of every process, by rank
``data_order``     seed, items, samples per epoch, next sample position (the sampler state,
                   counted in the global stream of all processes), ``world_size``
``config``         the params mapping of the run; ``params_hash``: its hash
``git_commit``     :func:`umdepth.tracking.git_commit` at the start of the run
``extra``          anything else the loop keeps (last loss terms, ...)
``digest``         SHA-256 over everything above (tensors by their bytes)
=================  =========================================================================

Under torchrun only process 0 writes (:mod:`umdepth.training.distributed`); every process reads
the file process 0 picked. Atomic writes (:func:`umdepth.atomic.torch_save`) mean our own writes
are never half-written, even under ``kill -9``. The digest catches what atomicity cannot: a file
truncated or damaged by a user's copy, which ``torch.load`` may read without an error (a flipped
byte inside a tensor loads silently). :func:`find_latest` skips such files with a warning.
"""

from __future__ import annotations

import hashlib
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from umdepth.atomic import torch_save

__all__ = [
    "FORMAT_VERSION",
    "CheckpointError",
    "ParamsMismatchError",
    "LoadedCheckpoint",
    "checkpoint_path",
    "list_checkpoints",
    "payload_digest",
    "save_checkpoint",
    "load_checkpoint",
    "find_latest",
    "prune",
    "remove_stale_temporaries",
    "check_compatible",
    "save_weights",
    "load_weights",
    "provenance_path",
]

FORMAT_VERSION = 1
_NAME = re.compile(r"^step_(\d{6,})\.pt$")
_REQUIRED = ("format_version", "stage", "step", "model", "params_hash", "digest")


class CheckpointError(RuntimeError):
    """A checkpoint file is unreadable, incomplete, damaged or of another format version."""


class ParamsMismatchError(RuntimeError):
    """A checkpoint was written by a run with other params (or another stage)."""


@dataclass(frozen=True)
class LoadedCheckpoint:
    path: Path
    payload: dict[str, Any]

    @property
    def step(self) -> int:
        return int(self.payload["step"])


def checkpoint_path(directory: str | Path, step: int) -> Path:
    """``<directory>/step_000123.pt``."""
    if step < 0:
        raise ValueError(f"step: expected int >= 0, got {step}")
    return Path(directory) / f"step_{step:06d}.pt"


def list_checkpoints(directory: str | Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of every ``step_*.pt`` in ``directory``, oldest first (not verified)."""
    d = Path(directory)
    if not d.is_dir():
        return []
    found = []
    for p in d.iterdir():
        m = _NAME.match(p.name)
        if m and p.is_file():
            found.append((int(m.group(1)), p))
    return sorted(found)


def _feed(h: "hashlib._Hash", obj: Any) -> None:
    # A type tag before each value so that e.g. "1" and 1, or [a, b] and [[a], b], differ.
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)};".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, Mapping):
        items = sorted(obj.items(), key=lambda kv: repr(kv[0]))
        h.update(f"D{len(items)};".encode())
        for k, v in items:
            _feed(h, k)
            _feed(h, v)
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'L' if isinstance(obj, list) else 'U'}{len(obj)};".encode())
        for v in obj:
            _feed(h, v)
    elif obj is None or type(obj) in (bool, int, float, str):
        # Exact types: a subclass (numpy scalar, torch's TorchVersion) would be saved but then
        # refused by torch.load(weights_only=True), making the checkpoint useless at resume.
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    else:
        raise TypeError(
            f"checkpoint payload: cannot store a {type(obj).__module__}.{type(obj).__name__} "
            "(expected tensors, None, bool, int, float, str, lists, tuples, dicts)"
        )


def payload_digest(payload: Mapping[str, Any]) -> str:
    """SHA-256 hex digest of a payload without its ``digest`` key."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in payload.items() if k != "digest"})
    return h.hexdigest()


def save_checkpoint(directory: str | Path, payload: Mapping[str, Any], *, keep_last: int) -> Path:
    """Write ``payload`` as ``step_<payload["step"]>.pt`` atomically, then prune old checkpoints.

    Args:
        directory: the checkpoint folder (created if needed).
        payload: the checkpoint dict (see the module docstring); ``format_version`` and
            ``digest`` are added here.
        keep_last: checkpoints to keep; older ones are deleted only after the new file is
            complete (renamed into place).

    Returns:
        The path written.
    """
    missing = [k for k in _REQUIRED if k not in payload and k not in ("format_version", "digest")]
    if missing:
        raise ValueError(f"save_checkpoint: payload lacks {missing}")
    data = {**payload, "format_version": FORMAT_VERSION}
    data["digest"] = payload_digest(data)
    path = checkpoint_path(directory, int(data["step"]))
    torch_save(path, data)
    prune(directory, keep_last, newest=int(data["step"]))
    return path


def load_checkpoint(
    path: str | Path, *, verify: bool = True, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Read and check one checkpoint.

    Raises:
        CheckpointError: unreadable/truncated file, missing keys, another format version, or a
            digest mismatch (damaged content); the message names the file.
    """
    p = Path(path)
    try:
        data = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as exc:  # truncated zips raise RuntimeError, empty files EOFError, ...
        detail = str(exc).splitlines()[0][:200] if str(exc) else "empty or truncated"
        raise CheckpointError(f"{p}: unreadable checkpoint ({type(exc).__name__}: {detail})") from exc
    if not isinstance(data, dict):
        raise CheckpointError(f"{p}: expected a checkpoint dict, got {type(data).__name__}")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"{p}: not a complete checkpoint (missing {missing})")
    if data["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{p}: checkpoint format version {data['format_version']}, this code reads version {FORMAT_VERSION}"
        )
    if verify and payload_digest(data) != data["digest"]:
        raise CheckpointError(f"{p}: content digest mismatch (the file is damaged, e.g. by an interrupted copy)")
    return data


def find_latest(directory: str | Path, *, map_location: str | torch.device = "cpu") -> LoadedCheckpoint | None:
    """The newest checkpoint of ``directory`` that loads and verifies, or None.

    Damaged or incomplete files are skipped with a :class:`UserWarning` naming them; they are not
    deleted (a user may want to inspect them). A stage asks for the resume point more than once, so
    each damaged file is warned about once per process (again if the file changes).
    """
    for _step, path in reversed(list_checkpoints(directory)):
        try:
            return LoadedCheckpoint(path, load_checkpoint(path, map_location=map_location))
        except CheckpointError as exc:
            if _first_report(path):
                warnings.warn(f"skipping checkpoint: {exc}", UserWarning, stacklevel=2)
    return None


_REPORTED_DAMAGED: set[tuple[str, int, int]] = set()


def _first_report(path: Path) -> bool:
    """True the first time this version (size, mtime) of a damaged file is seen in this process."""
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    except OSError:
        return True
    if key in _REPORTED_DAMAGED:
        return False
    _REPORTED_DAMAGED.add(key)
    return True


def prune(directory: str | Path, keep_last: int, *, newest: int | None = None) -> list[Path]:
    """Delete all but the ``keep_last`` newest checkpoints with step <= ``newest``.

    Files with a step above ``newest`` (the checkpoint just written) are left alone: they can
    only come from elsewhere (a user's copy), and a damaged one must never count among the kept.

    Returns:
        The deleted paths.
    """
    if keep_last < 1:
        raise ValueError(f"keep_last: expected int >= 1, got {keep_last}")
    ckpts = [(s, p) for s, p in list_checkpoints(directory) if newest is None or s <= newest]
    doomed = [p for _s, p in ckpts[:-keep_last]]
    for p in doomed:
        p.unlink(missing_ok=True)
    return doomed


def remove_stale_temporaries(directory: str | Path) -> list[Path]:
    """Delete temporaries of atomic writes killed midway (``.step_000123.pt.*.tmp``)."""
    d = Path(directory)
    if not d.is_dir():
        return []
    stale = [p for p in d.glob(".step_*.pt.*.tmp") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def check_compatible(ckpt: LoadedCheckpoint, *, params_hash: str, stage: str, force: bool = False) -> None:
    """Refuse to resume from a checkpoint of another stage or params hash unless ``force``.

    Raises:
        ParamsMismatchError: naming the file and both hashes (or stages).
    """
    got_stage, got_hash = ckpt.payload["stage"], ckpt.payload["params_hash"]
    problems = []
    if got_stage != stage:
        problems.append(f"it was written by stage {got_stage!r}, this is stage {stage!r}")
    if got_hash != params_hash:
        problems.append(f"its params hash is {got_hash}, the current params hash is {params_hash}")
    if not problems:
        return
    message = (
        f"{ckpt.path}: cannot resume: " + "; ".join(problems) + ". Start over with resume=False "
        "(it removes the checkpoints of this folder) or pass force=True (--force) to load it anyway."
    )
    if not force:
        raise ParamsMismatchError(message)
    warnings.warn(message.replace("cannot resume", "resuming anyway (force)"), UserWarning, stacklevel=2)


def provenance_path(weights: str | Path) -> Path:
    """The sidecar of a weights file: ``model.pt`` -> ``model.json``."""
    return Path(weights).with_suffix(".json")


def save_weights(
    path: str | Path,
    model_state: Mapping[str, torch.Tensor],
    meta: Mapping[str, Any],
    *,
    provenance: Mapping[str, Any] | None = None,
) -> None:
    """Write the final weights (``{"model": state, **meta, "format_version"}``) atomically.

    ``meta`` goes into the weights file, so keep it to what describes the network (the same weights
    then give the same bytes). ``provenance`` (commit, params hash, steps, the run's params) goes to
    the JSON sidecar :func:`provenance_path`, written after the weights.
    """
    torch_save(path, {**meta, "model": dict(model_state), "format_version": FORMAT_VERSION})
    if provenance is not None:
        from umdepth.atomic import write_json

        write_json(provenance_path(path), dict(provenance))


def load_weights(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a file written by :func:`save_weights`, with its provenance sidecar merged in (when present).

    Raises:
        CheckpointError: unreadable file or not a weights file.
    """
    p = Path(path)
    try:
        data = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"{p}: unreadable weights file ({type(exc).__name__})") from exc
    if not isinstance(data, dict) or "model" not in data:
        raise CheckpointError(f"{p}: expected a weights file with a 'model' state dict")
    side = provenance_path(p)
    if side.is_file():  # the provenance sidecar fills in what the weights file does not hold itself
        import json

        try:
            extra = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise CheckpointError(f"{side}: unreadable provenance sidecar of {p} ({exc})") from exc
        if isinstance(extra, dict):
            config = {**(extra.get("config") or {}), **(data.get("config") or {})}
            data = {**extra, **data, "config": config}
    return data
