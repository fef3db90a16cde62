"""The ``umdepth`` command line: one entry for every user-facing job.

Subcommands register themselves from their own packages (``register(subparsers)``), so this file
only dispatches. Errors that users cause (bad params, missing files) print one clear line and exit
with status 2 instead of a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

# command -> the module that registers it; imported lazily: a call imports only its own command's
# module (`umdepth config check` loads no torch, cv2 or mlflow), `umdepth --help` imports them all.
_COMMANDS = {
    "config": "umdepth.commands.config_cmd",
    "prepare": "umdepth.commands.prepare_cmd",
    "compare": "umdepth.commands.compare_cmd",
    "evaluate": "umdepth.evaluation.cli",
    "predict": "umdepth.inference.cli",
    "report": "umdepth.reporting.cli",
    "tracking": "umdepth.commands.tracking_cmd",
}


class UserError(Exception):
    """Raised for problems the user can fix; printed without a traceback."""


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with ``argv`` naming a command, only that command's module is imported."""
    parser = argparse.ArgumentParser(prog="umdepth", description="UM-Depth reproducibility and benchmark harness")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    first = next((a for a in (argv or ()) if not a.startswith("-")), None)
    names = [_COMMANDS[first]] if first in _COMMANDS else list(_COMMANDS.values())
    for name in names:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):  # a command package that is not part of this build yet
                continue
            raise
        module.register(sub)
    return parser


# Errors a user causes and can fix (bad params, missing or malformed files, an unreachable tracking
# server, a stopped training run): (module, class) pairs, imported only when a command fails.
_USER_ERRORS = (
    ("umdepth.schema", "ConfigError"),
    ("umdepth.data.depth_gt", "DepthGTError"),
    ("umdepth.data.manifest", "PrepareError"),
    ("umdepth.data.kitti_poses", "PoseFileError"),
    ("umdepth.data.images", "ImageError"),
    ("umdepth.data.kitti_calib", "CalibError"),
    ("umdepth.data.velodyne", "VelodyneError"),
    ("umdepth.data.splits", "SplitError"),
    ("umdepth.data.oxts", "OxtsError"),
    ("umdepth.data.kitti_odometry", "OdometryError"),
    ("umdepth.data.cityscapes", "CityscapesError"),
    ("umdepth.data.synthetic.truth", "TruthError"),
    ("umdepth.data.synthetic.write_kitti_raw", "LayoutError"),
    ("umdepth.evaluation.depth_protocol", "EvaluationInputError"),
    ("umdepth.models.weights", "WeightsError"),
    ("umdepth.tracking", "TrackingError"),
    ("umdepth.training.checkpoint", "CheckpointError"),
    ("umdepth.training.flow_cache", "FlowCacheError"),
    ("umdepth.training.loop", "NonFiniteLossError"),
    ("umdepth.inference.predict", "PredictError"),
)


def _is_user_error(exc: BaseException) -> bool:
    if isinstance(exc, (UserError, FileNotFoundError)):
        return True
    for module_name, class_name in _USER_ERRORS:
        module = sys.modules.get(module_name)  # an error class can only be raised if its module is loaded
        cls = getattr(module, class_name, None) if module else None
        if cls is not None and isinstance(exc, cls):
            return True
    return False


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Exception as exc:
        if not _is_user_error(exc):
            raise
        print(f"umdepth {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"umdepth {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
