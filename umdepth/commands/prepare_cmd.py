"""``umdepth prepare DATASET``: render (synthetic) or index (real) a dataset, export its GT.

The DVC stages ``prepare_<dataset>`` call :func:`run_prepare` with the default output folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from umdepth.commands.config_cmd import add_params_args

DATASETS = ("kitti_raw", "odometry", "cityscapes")


def default_out(dataset: str) -> Path:
    return Path("artifacts") / f"prepare_{dataset}"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("prepare", help="render (synthetic) or index (real) a dataset and export its ground truth")
    p.add_argument("dataset", choices=(*DATASETS, "all"))
    p.add_argument("--out", default=None, help="output folder (default: artifacts/prepare_<dataset>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_params_args(p)
    p.set_defaults(func=_run)


def run_prepare(
    dataset: str,
    *,
    params_path: str = "params.yaml",
    overrides: Sequence[str] = (),
    out: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """Prepare one dataset and log the run (params of ``data``, manifest numbers) to MLflow."""
    from umdepth.config import load_params
    from umdepth.data.prepare import PREPARERS
    from umdepth.schema import to_dict
    from umdepth.tracking import start_run

    params = load_params(params_path, overrides)
    out_dir = Path(out) if out else default_out(dataset)
    section = {"profile": params.profile, "data": to_dict(params.data)}
    with start_run(params.tracking, stage=f"prepare_{dataset}", params=section) as run:
        manifest = PREPARERS[dataset](params.data, out_dir, progress=progress)
        numbers = {f"count/{k}": v for k, v in manifest.get("counts", {}).items()}
        render = manifest.get("render") or {}
        for key in ("frames_total", "frames_rendered", "seconds", "frames_per_s"):
            if render.get(key) is not None:
                numbers[f"render/{key}"] = render[key]
        numbers["seconds"] = manifest["seconds"]
        run.log_metrics(numbers)
        run.log_artifact(out_dir / "manifest.json")
    render_txt = ""
    if render.get("frames_rendered"):
        render_txt = (
            f", rendered {render['frames_rendered']} frames in {render['seconds']:.1f} s "
            f"({render['frames_per_s']:.1f} frames/s)"
        )
    print(
        f"prepare {dataset}: {manifest['source']} -> {out_dir}{render_txt}, total {manifest['seconds']:.1f} s",
        file=sys.stderr,
    )
    return manifest


def _run(args: argparse.Namespace) -> int:
    datasets = DATASETS if args.dataset == "all" else (args.dataset,)
    if args.out and len(datasets) > 1:
        from umdepth.cli import UserError

        raise UserError("--out works with one dataset at a time")
    for ds in datasets:
        run_prepare(ds, params_path=args.params, overrides=args.overrides, out=args.out, progress=not args.no_progress)
    return 0
