"""``umdepth compare``: evaluated rows (default: Table IV's ablations) side by side, as a table or CSV.

See :mod:`umdepth.stages.compare` for the sources (DVC metrics JSONs or MLflow) and the filters.
"""

from __future__ import annotations

import argparse
import sys

from umdepth.commands.config_cmd import add_params_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare", help="evaluated rows side by side (default: the ablation rows), from artifacts/ or MLflow"
    )
    p.add_argument(
        "--source",
        choices=("artifacts", "mlflow"),
        default="artifacts",
        help="artifacts/evaluate/*/metrics.json (default) or the MLflow store",
    )
    p.add_argument("--artifacts", default="artifacts", help="the artifacts folder (source artifacts)")
    rows = p.add_mutually_exclusive_group()
    rows.add_argument(
        "--model",
        action="append",
        default=None,
        metavar="MODEL",
        help="only these models (repeatable; e.g. student, teacher, ablation_no_flow)",
    )
    rows.add_argument("--all", action="store_true", help="every evaluated model, not only the ablation rows")
    p.add_argument("--profile", default=None, help="only rows of this profile (embedded, smoke, paper, ...)")
    p.add_argument("--seed", type=int, action="append", default=None, help="only these seeds (repeatable)")
    p.add_argument(
        "--metric",
        action="append",
        default=None,
        help="columns (repeatable; default abs_rel sq_rel rmse rmse_log a1; e.g. regions/dynamic/abs_rel)",
    )
    p.add_argument("--aggregate", action="store_true", help="one mean ± std row per model over its seeds")
    p.add_argument("--csv", action="store_true", help="CSV instead of the terminal table")
    add_params_args(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from umdepth.config import load_params
    from umdepth.stages import compare

    params = load_params(args.params, args.overrides) if Path(args.params).is_file() else None
    if args.source == "mlflow":
        if params is None:
            from umdepth.cli import UserError

            raise UserError(f"{args.params}: not found (needed for the tracking section of --source mlflow)")
        rows = compare.rows_from_mlflow(params.tracking, profile=args.profile)
    else:
        rows = compare.rows_from_artifacts(args.artifacts)
    models = args.model
    if models is None and not args.all:
        if params is not None:
            models = [r.model for r in params.report.ablation_rows]
        else:
            models = sorted({r.model for r in rows if r.model.startswith("ablation_")}) + ["student"]
    selected = compare.select_rows(rows, models=models, profile=args.profile, seeds=args.seed)
    if args.aggregate:
        selected = compare.aggregate_rows(selected)
    metrics = args.metric or list(compare.DEFAULT_METRICS)
    if not selected:
        print(
            f"umdepth compare: no evaluated rows match (source {args.source}); run `dvc repro` first", file=sys.stderr
        )
        return 1
    if args.metric:  # the defaults are depth metrics: a pose-only selection shows them as "-"
        try:
            compare.check_metrics(selected, metrics)
        except compare.UnknownMetricError as exc:
            from umdepth.cli import UserError

            raise UserError(str(exc)) from None
    sys.stdout.write(compare.render_csv(selected, metrics) if args.csv else compare.render_table(selected, metrics))
    return 0
