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

# (module, what it adds) — imported lazily so `umdepth --help` stays fast.
_COMMANDS = (
    "umdepth.commands.config_cmd",
    "umdepth.commands.prepare_cmd",
    "umdepth.evaluation.cli",
    "umdepth.inference.cli",
    "umdepth.reporting.cli",
)


class UserError(Exception):
    """Raised for problems the user can fix; printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="umdepth", description="UM-Depth reproducibility and benchmark harness")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):  # a command package that is not part of this build yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from umdepth.data.depth_gt import DepthGTError
    from umdepth.data.prepare import PrepareError
    from umdepth.schema import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigError, UserError, DepthGTError, PrepareError, FileNotFoundError) as exc:
        print(f"umdepth {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"umdepth {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
