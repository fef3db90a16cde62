"""RPKNet (Morimitsu et al. 2024), the paper's flow network, through the ``ptlflow`` package.

Optional: imported lazily, and only when the user gives a checkpoint path (weights are never
downloaded). Settings that matter with the released weights (components-notes.md):
``group_norm_num_groups=4`` (the class default 8 loads silently and gives different flow),
``iters=32``, one-sided input padding (``input_pad_one_side``) and BGR input in [0, 1] (ptlflow's
convention; RPKNet does not swap channels). ptlflow's own padding/unpadding returns flow at the input
size. ``pip install ptlflow`` replaces the CPU torch with a CUDA build; ``pip install --no-deps
ptlflow==0.4.2`` plus the import shim described in components-notes.md works on the CPU torch. Not
run here (no weights on this machine); the error paths are tested.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from umdepth.models.flow.base import FlowProvider

__all__ = ["RPKNetFlow", "RPKNetUnavailable"]


class RPKNetUnavailable(ImportError):
    """ptlflow (with RPKNet) cannot be imported."""


def _import_rpknet() -> Any:
    try:
        from ptlflow.models.rpknet.rpknet import RPKNet  # type: ignore[import-not-found]
    except Exception as exc:  # ImportError, or a broken dependency chain inside ptlflow
        raise RPKNetUnavailable(
            "flow.method 'rpknet' needs the ptlflow package with RPKNet (e.g. `pip install --no-deps "
            "ptlflow==0.4.2` plus its small import shim, see components-notes.md); import failed: "
            f"{type(exc).__name__}: {exc}. Use flow.method 'dis' for the weight-free teacher."
        ) from exc
    return RPKNet


def _construct(cls: Any, iters: int, groups: int) -> Any:
    settings = {"iters": iters, "group_norm_num_groups": groups, "input_pad_one_side": True}
    parser_fn = getattr(cls, "add_model_specific_args", None)
    if callable(parser_fn):  # ptlflow versions whose models take an argparse Namespace
        args = parser_fn().parse_args([])
        for key, value in settings.items():
            setattr(args, key, value)
        return cls(args)
    return cls(**settings)  # ptlflow versions with explicit keyword init arguments


class RPKNetFlow(FlowProvider):
    """RPKNet flow from a local checkpoint.

    Args:
        weights: path of a ptlflow RPKNet checkpoint (``{"state_dict": ...}``), loaded strictly.
        iters: refinement iterations.
        group_norm_groups: ``group_norm_num_groups`` of the model (4 for the released weights).
        device: torch device.

    Raises:
        FileNotFoundError: ``weights`` does not exist (checked before importing ptlflow).
        RPKNetUnavailable: ptlflow is not installed or fails to import.
    """

    name = "rpknet"

    def __init__(
        self,
        weights: str | os.PathLike[str] | None,
        *,
        iters: int = 32,
        group_norm_groups: int = 4,
        device: str = "cpu",
    ) -> None:
        if weights is None or not str(weights):
            raise FileNotFoundError("weights: RPKNet needs a checkpoint path (flow.rpknet_weights), got none")
        path = Path(weights)
        if not path.is_file():
            raise FileNotFoundError(f"weights: RPKNet checkpoint {str(path)!r} does not exist")
        import torch

        cls = _import_rpknet()
        model = _construct(cls, iters, group_norm_groups)
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        state = ckpt.get("state_dict", ckpt) if isinstance(ckpt, dict) else ckpt
        model.load_state_dict(state, strict=True)
        self.model = model.to(device).eval()
        self.device = device
        self._torch = torch

    def compute(self, img_t: np.ndarray, img_ref: np.ndarray, frames: tuple[int, int] | None) -> np.ndarray:
        torch = self._torch
        # RGB uint8 -> BGR float in [0, 1], (1, 2, 3, H, W)
        pair = np.stack([img_t[..., ::-1], img_ref[..., ::-1]]).astype(np.float32) / 255.0
        images = torch.from_numpy(pair).permute(0, 3, 1, 2).unsqueeze(0).to(self.device)
        with torch.no_grad():
            flow = self.model({"images": images})["flows"][0, 0]  # (2, H, W)
        return flow.permute(1, 2, 0).float().cpu().numpy()
