"""Load a user-given checkpoint file into a module by parameter name, with clear errors.

Pretrained weights are never downloaded: the user names a file (``encoder.weights`` in params.yaml).
A checkpoint may be a bare state dict or wrap one under ``"state_dict"``, ``"model"`` or
``"model_state_dict"`` (DeiT-style training scripts, which GroupMamba uses, save ``{"model": ...}``);
a DataParallel ``"module."`` prefix is stripped.

Every key of the module must be found with the right shape (BatchNorm's ``num_batches_tracked``
counters excepted: old torchvision files lack them); checkpoint keys the module does not have fail the
load unless they start with one of the ``ignored_prefixes`` (classifier heads), in which case they are
listed as ``unexpected`` in the :class:`LoadReport`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

__all__ = ["WeightsError", "LoadReport", "read_state_dict", "load_state_dict_by_name", "load_weights"]

_WRAPPER_KEYS = ("state_dict", "model", "model_state_dict")
_OPTIONAL_SUFFIXES = ("num_batches_tracked",)
_LIST_AT_MOST = 12


class WeightsError(RuntimeError):
    """A checkpoint file is missing, unreadable, or does not match the module's parameters."""


@dataclass(frozen=True)
class LoadReport:
    """What a load did: keys loaded, checkpoint keys ignored (``unexpected``), module keys left as initialised."""

    source: str
    loaded: tuple[str, ...]
    unexpected: tuple[str, ...]
    missing: tuple[str, ...]


def _listing(keys: list[str]) -> str:
    shown = ", ".join(keys[:_LIST_AT_MOST])
    more = f" (+{len(keys) - _LIST_AT_MOST} more)" if len(keys) > _LIST_AT_MOST else ""
    return shown + more


def read_state_dict(path: str | os.PathLike[str]) -> dict[str, Tensor]:
    """Read a state dict from ``path`` (tensors only, loaded on the CPU, no pickled code).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        WeightsError: the file is not a torch checkpoint or holds no mapping of tensors.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"weights file {str(p)!r} does not exist "
            "(pretrained weights are loaded from a path you give, never downloaded)"
        )
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - re-raised with the file name
        raise WeightsError(
            f"weights file {str(p)!r}: cannot be read as a torch checkpoint ({type(exc).__name__}: {exc})"
        ) from exc
    # Unwrap {"model": {...}} / {"state_dict": {...}} (possibly nested once more).
    for _ in range(2):
        if isinstance(obj, Mapping):
            inner = next((obj[k] for k in _WRAPPER_KEYS if isinstance(obj.get(k), Mapping)), None)
            if inner is not None:
                obj = inner
    if not isinstance(obj, Mapping) or not obj:
        raise WeightsError(
            f"weights file {str(p)!r}: expected a state dict (mapping of parameter name to tensor), "
            f"got {type(obj).__name__}"
        )
    bad = [str(k) for k, v in obj.items() if not isinstance(v, Tensor)]
    if bad:
        raise WeightsError(f"weights file {str(p)!r}: entries that are not tensors: {_listing(bad)}")
    sd = {str(k): v for k, v in obj.items()}
    if sd and all(k.startswith("module.") for k in sd):
        sd = {k[len("module.") :]: v for k, v in sd.items()}
    return sd


def load_state_dict_by_name(
    module: nn.Module,
    state_dict: Mapping[str, Tensor],
    *,
    source: str = "<state dict>",
    ignored_prefixes: tuple[str, ...] = (),
) -> LoadReport:
    """Copy ``state_dict`` into ``module`` by name; fail listing every mismatch.

    Args:
        module: the receiving module.
        state_dict: name -> tensor.
        source: how to name the origin in messages (the file path).
        ignored_prefixes: checkpoint keys starting with one of these may be absent from ``module``.

    Raises:
        WeightsError: module keys absent from the checkpoint, checkpoint keys the module lacks (outside
            ``ignored_prefixes``), or shape mismatches; all of them listed.
    """
    own = module.state_dict()
    missing = [k for k in own if k not in state_dict and not k.endswith(_OPTIONAL_SUFFIXES)]
    unexpected = [k for k in state_dict if k not in own]
    not_ignored = [k for k in unexpected if not k.startswith(ignored_prefixes)]
    shapes = [
        f"{k} (module {tuple(own[k].shape)}, checkpoint {tuple(state_dict[k].shape)})"
        for k in own
        if k in state_dict and own[k].shape != state_dict[k].shape
    ]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing key(s): {_listing(missing)}")
    if not_ignored:
        problems.append(f"{len(not_ignored)} unexpected key(s): {_listing(not_ignored)}")
    if shapes:
        problems.append(f"{len(shapes)} shape mismatch(es): {_listing(shapes)}")
    if problems:
        raise WeightsError(f"weights {source} do not match {type(module).__name__}: " + "; ".join(problems))
    matched = {k: v for k, v in state_dict.items() if k in own}
    module.load_state_dict(matched, strict=False)
    absent = tuple(k for k in own if k not in state_dict)
    return LoadReport(source=source, loaded=tuple(matched), unexpected=tuple(unexpected), missing=absent)


def load_weights(module: nn.Module, path: str | os.PathLike[str]) -> LoadReport:
    """Read ``path`` and load it into ``module`` (an encoder adapts the checkpoint layout first).

    Modules with ``adapt_checkpoint`` (e.g. a multi-image ResNet repeating ``conv1``) and
    ``checkpoint_ignored_prefixes`` (classifier heads) are honoured.
    """
    sd = read_state_dict(path)
    adapt = getattr(module, "adapt_checkpoint", None)
    if callable(adapt):
        sd = adapt(sd)
    ignored = tuple(getattr(module, "checkpoint_ignored_prefixes", ()))
    return load_state_dict_by_name(module, sd, source=repr(str(path)), ignored_prefixes=ignored)
