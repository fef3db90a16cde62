"""Motion mask (eqs. (10)-(12)) upper bounds: M_flow against the synthetic truth per flow source and rule.

:func:`umdepth.evaluation.mechanisms.motion_mechanisms` with the true depth and pose, for the flow sources
DIS at the training size, DIS at the rendered size (flow resized) and the true flow, under the paper's rule
(tau = the per-image mean of ||F - F_hat||) and the relative rule (our extension). Pooled over the test split.

- ``python -m benchmarks.bench_mechanisms``: the embedded world's test split, read from the prepared
  ``artifacts/prepare_kitti_raw`` when it exists, else rendered in memory from ``params.yaml``'s
  ``data.synthetic`` (the frames ``umdepth prepare kitti_raw`` writes, not written to disk); prints the table and
  writes ``reports/mechanisms.json``. Options: ``--prepared DIR``, ``--params``, ``--json``, ``--height`` /
  ``--width`` (default: ``training.student``'s), ``--dis-preset``, ``--relative-stds``, ``--min-threshold``,
  ``--split train`` (the training drives, rendered in memory: to choose a setting without the test split).
- ``python -m benchmarks --only mechanisms``: the same comparison timed per flow source on a small world (the
  table of each source in its variant's ``info``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.harness import Case, Variant

_PREPARED = Path("artifacts/prepare_kitti_raw")


def _small_world(quick: bool):
    from umdepth.config.synthetic import SyntheticConfig, SyntheticKittiRawConfig

    raw = SyntheticKittiRawConfig(
        dates=("2011_09_26",),
        drives_per_date=2,
        frames_per_drive=4 if quick else 12,
        width=104 if quick else 416,
        height=32 if quick else 128,
        test_drives=1,
        stereo=False,
    )
    return SyntheticConfig(kitti_raw=raw)


def _variant(source: str, frames: list, height: int, width: int) -> Variant:
    from umdepth.evaluation.mechanisms import motion_mechanisms

    info: dict[str, Any] = {}

    def fn(_state) -> None:
        result = motion_mechanisms(frames, height, width, flow_sources=(source,))
        info["rows"] = [
            {k: r[k] for k in ("rule", "precision", "recall", "iou", "truth_fraction", "pred_fraction")}
            for r in result["rows"]
        ]
        info["flow_error"] = result["flow_error"][source]

    return Variant(source, fn, info=info)


def cases(quick: bool) -> list[Case]:
    from umdepth.evaluation.mechanisms import FLOW_SOURCES
    from umdepth.evaluation.world_frames import world_frames

    syn = _small_world(quick)
    frames = world_frames(syn)
    height, width = (32, 96) if quick else (64, 192)
    return [
        Case(
            name=f"motion_mechanisms {len(frames)} frames {width}x{height}",
            variants=[_variant(s, frames, height, width) for s in FLOW_SOURCES],
            repeats=1 if quick else 3,
            warmup=0,
            info={
                "world": f"{syn.kitti_raw.width}x{syn.kitti_raw.height}, "
                f"one test drive of {syn.kitti_raw.frames_per_drive} frames",
                "unit": "one call scores every frame under both rules of eq. (12)",
            },
            target="accuracy, not speed: see each variant's info (python -m benchmarks.bench_mechanisms: full split)",
        )
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_mechanisms", description=__doc__.split("\n")[0])
    parser.add_argument("--prepared", default=str(_PREPARED), help="prepared KITTI raw folder (read when present)")
    parser.add_argument("--params", default="params.yaml", help="params file (the world rendered otherwise)")
    parser.add_argument("--json", default="reports/mechanisms.json", help="where to write the JSON record")
    parser.add_argument("--height", type=int, default=None, help="training height (default: training.student's)")
    parser.add_argument("--width", type=int, default=None, help="training width (default: training.student's)")
    parser.add_argument("--dis-preset", default=None, help="DIS preset (default: models.flow.dis_preset)")
    parser.add_argument("--relative-stds", type=float, default=None, help="k of the relative rule (default: 2)")
    parser.add_argument(
        "--split",
        choices=("test", "train"),
        default="test",
        help="train: the other drives, rendered in memory (to choose a setting without the test split)",
    )
    parser.add_argument("--min-threshold", type=float, default=None, help="floor of eq. (12) in pixels (default: none)")
    args = parser.parse_args(argv)

    from benchmarks.harness import environment
    from umdepth.atomic import write_json
    from umdepth.config import load_params
    from umdepth.evaluation.mechanisms import (
        format_table,
        motion_mechanisms,
        moving_fraction,
        prepared_frames,
    )
    from umdepth.evaluation.world_frames import world_frames
    from umdepth.schema import to_dict

    params = load_params(args.params)
    height = args.height or params.training.student.height
    width = args.width or params.training.student.width
    preset = args.dis_preset or params.models.flow.dis_preset
    prepared = Path(args.prepared)
    t0 = time.perf_counter()
    if args.split == "test" and (prepared / "manifest.json").is_file():
        frames, source = prepared_frames(prepared), str(prepared)
        layout = prepared / "dataset" / "umdepth_layout.json"
        world = json.loads(layout.read_text()).get("config") if layout.is_file() else None
    else:
        frames = world_frames(params.data.synthetic, split=args.split)
        source = f"{args.split} drives rendered in memory from {args.params}"
        world = to_dict(params.data.synthetic)
    t_frames = time.perf_counter() - t0
    result = motion_mechanisms(
        frames,
        height,
        width,
        dis_preset=preset,
        min_threshold=args.min_threshold,
        relative_stds=args.relative_stds,
    )
    result.update(
        frames_source=source,
        moving_fraction_native=moving_fraction(frames),
        world=world,
        seconds={"frames": round(t_frames, 2), "mechanisms": round(time.perf_counter() - t0 - t_frames, 2)},
        environment=environment(),
    )
    print(format_table(result))
    print(f"moving pixels at the rendered size: {100 * result['moving_fraction_native']:.2f} %  ({source})")
    write_json(args.json, result)
    print(f"[bench] wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
