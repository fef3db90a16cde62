"""``prepare_flow@<set>``: the optical flow of every training pair, computed once by the frozen flow teacher.

The flow teacher (``models.flow``, eq. (10)) never trains, so each set's cache
(:mod:`umdepth.training.flow_cache`) is computed once per training size and read by the student runs'
items: ``kitti`` (the KITTI raw train split, at ``training.student``'s size and at every
``report.extra_resolutions``), ``odometry`` (sequences 00-08, ``training.odometry``) and ``cityscapes``
(``training.cityscapes``). Output: ``artifacts/prepare_flow/<set>/<W>x<H>/`` (``persist: true``:
a killed computation resumes pair by pair). A cache of other settings (provider, dtype, ...) is
derived data: it is removed and recomputed; sizes no longer trained are removed.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

from umdepth.config import Params
from umdepth.schema import to_dict
from umdepth.stages.common import frame_ids_of, train_dataset
from umdepth.stages.runs import ARTIFACTS, FLOW_SETS, flow_dir
from umdepth.stages.sections import parse_resolution
from umdepth.tracking import start_run

__all__ = ["run_prepare_flow", "flow_sizes"]


def flow_sizes(params: Params, flow_set: str) -> list[tuple[int, int]]:
    """``(width, height)`` of every training size the set's runs use."""
    _, section = FLOW_SETS[flow_set]
    cfg = getattr(params.training, section)
    sizes = [(cfg.width, cfg.height)]
    if flow_set == "kitti":
        sizes += [parse_resolution(r, "report.extra_resolutions") for r in params.report.extra_resolutions]
    return list(dict.fromkeys(sizes))


def _settings_differ(out: Path, provider_name: str, params: Params, width: int, height: int) -> bool:
    import json

    from umdepth.training.flow_cache import MANIFEST

    path = out / MANIFEST
    if not path.is_file():
        return False
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return True
    cfg = params.flow_cache
    want = {
        "provider": provider_name,
        "height": height,
        "width": width,
        "dtype": cfg.dtype,
        "resolution": cfg.resolution,
        "source_ids": [int(f) for f in cfg.source_ids],
    }
    return any(old.get(k) != v for k, v in want.items())


def run_prepare_flow(params: Params, flow_set: str, *, progress: bool = False) -> dict[str, Any]:
    """Compute (or complete) the flow caches of ``flow_set`` (``kitti``, ``odometry``, ``cityscapes``)."""
    from umdepth.models.flow import build_flow_provider
    from umdepth.training.flow_cache import compute_flow_cache

    if flow_set not in FLOW_SETS:
        raise KeyError(f"flow set: expected one of {', '.join(FLOW_SETS)}, got {flow_set!r}")
    if params.models.flow.method == "oracle":
        raise ValueError(
            "models.flow.method: the pipeline's flow cache needs a flow teacher that reads images (dis or rpknet), got "
            "'oracle'"
        )
    dataset, section = FLOW_SETS[flow_set]
    cfg = getattr(params.training, section)
    provider = build_flow_provider(params.models.flow)
    name = str(getattr(provider, "name", type(provider).__name__))
    sizes = flow_sizes(params, flow_set)
    summary: dict[str, Any] = {}
    stage = f"prepare_flow@{flow_set}"
    with start_run(
        params.tracking,
        stage=stage,
        params={
            "flow": to_dict(params.models.flow),
            "flow_cache": to_dict(params.flow_cache),
            "sizes": [f"{w}x{h}" for w, h in sizes],
        },
    ) as tracker:
        for width, height in sizes:
            out = flow_dir(flow_set, width, height)
            if _settings_differ(out, name, params, width, height):
                shutil.rmtree(out)  # derived data of other settings: recompute rather than refuse
            t0 = time.perf_counter()
            ds = train_dataset(
                dataset,
                cfg,
                height=height,
                width=width,
                is_train=False,
                seed=None,
                frame_ids=frame_ids_of(cfg, extra=params.flow_cache.source_ids),
            )
            result = compute_flow_cache(ds, provider, out, config=params.flow_cache, progress=progress)
            seconds = time.perf_counter() - t0
            key = f"{width}x{height}"
            summary[key] = {
                "pairs": result.pairs,
                "computed": result.computed,
                "invalid": result.invalid,
                "seconds": round(seconds, 2),
            }
            tracker.log_metrics(
                {f"{key}/pairs": result.pairs, f"{key}/computed": result.computed, f"{key}/seconds": seconds}
            )
            print(
                f"{stage}: {key}: {result.pairs} pairs ({result.computed} computed, {result.invalid} without a source "
                f"frame) in {seconds:.1f} s"
            )
        keep = {f"{w}x{h}" for w, h in sizes}
        root = ARTIFACTS / "prepare_flow" / flow_set
        for stale in sorted(p for p in root.iterdir() if p.is_dir() and p.name not in keep):
            shutil.rmtree(stale)  # a size no longer trained
    return summary
