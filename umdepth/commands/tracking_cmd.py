"""``umdepth tracking url``: where to open the runs of the configured experiment in the MLflow UI."""

from __future__ import annotations

import argparse

from umdepth.commands.config_cmd import add_params_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tracking", help="the MLflow store of the runs (tracking section of params.yaml)")
    p.add_argument(
        "action",
        choices=("url",),
        help="url: print the link to the experiment's runs table (open it while `mlflow ui` runs)",
    )
    p.add_argument("--host", default="127.0.0.1", help="host `mlflow ui` listens on (default: 127.0.0.1)")
    p.add_argument("--port", type=int, default=5000, help="port `mlflow ui` listens on (default: 5000)")
    add_params_args(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from umdepth.config import load_params
    from umdepth.tracking import runs_url

    print(runs_url(load_params(args.params, args.overrides).tracking, host=args.host, port=args.port))
    return 0
