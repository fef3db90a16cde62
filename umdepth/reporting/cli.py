"""``umdepth report build|mapping|published|check-paper``: the report from artifacts, and its inputs.

- ``build``: Tables I–IV (+ per-region, uncertainty), figures and the run's README into ``--out``.
  The mapping is ``--mapping FILE`` (YAML, see ``mapping``) or the default one built from the
  ``report`` section of ``--params`` (the params defaults when the file or the section is absent),
  exactly as the ``report`` stage builds it (:func:`umdepth.reporting.build.report_mapping`), so
  both write the same report. Exit 0 even with missing artifacts (they are "not run" cells and
  warnings); ``--strict`` exits 1 then; exit 2 when pdflatex is installed and rejects ``tables.tex``.
- ``mapping``: print the mapping ``build`` would use, as YAML (a starting point for ``--mapping``).
- ``published``: print the paper's published tables (from the packaged YAML) as Markdown.
- ``check-paper``: compare the published YAML with the paper's LaTeX source; exit 1 on a difference.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

__all__ = ["register", "resolve_mapping"]


def resolve_mapping(
    mapping_path: str | None, params_path: str, overrides: Sequence[str] = (), artifacts: str = "artifacts"
) -> tuple[object, str]:
    """The mapping to build from, and a line saying where it came from.

    Without ``mapping_path`` it is the ``report`` stage's: :func:`~umdepth.reporting.build.report_mapping`
    of the params' ``report`` section (read as the stage reads params: :func:`umdepth.config.load_params`),
    its curve stages resolved in ``artifacts``.

    Raises:
        ConfigError: the mapping file or the params are invalid (dotted key path).
    """
    from umdepth.config import Params, load_params, load_raw_params
    from umdepth.reporting.build import report_mapping
    from umdepth.reporting.mapping import load_mapping
    from umdepth.schema import ConfigError

    if mapping_path:
        return load_mapping(mapping_path), f"mapping {mapping_path}"
    if Path(params_path).is_file():
        section = "report" in load_raw_params(params_path, overrides)
        cfg = load_params(params_path, overrides).report
        where = f"default mapping from {params_path} (report section{'' if section else ' absent: defaults'})"
        return report_mapping(cfg, artifacts), where
    if overrides:
        raise ConfigError(f"{params_path}: not found, cannot apply --set overrides")
    return report_mapping(Params().report, artifacts), f"default mapping ({params_path} not found: defaults)"


def _build(args: argparse.Namespace) -> int:
    from umdepth.reporting.build import build_report
    from umdepth.reporting.latex_pdf import LatexBuildError

    mapping, where = resolve_mapping(args.mapping, args.params, args.overrides, args.artifacts)
    artifacts = Path(args.artifacts)
    if not artifacts.is_dir():
        print(
            f"umdepth report build: warning: {artifacts} does not exist; every measured row will be 'not run'",
            file=sys.stderr,
        )
    try:
        result = build_report(mapping, artifacts, args.out)  # type: ignore[arg-type]
    except LatexBuildError as exc:
        print(f"umdepth report build: error: {exc}; the previous report in {args.out} is unchanged", file=sys.stderr)
        return 2
    print(f"report: {len(result.files)} files in {result.out_dir} ({where})")
    for w in result.warnings:
        print(f"  warning: {w}")
    print(f"  {result.not_run} measured row(s) not run, {len(result.warnings)} warning(s)")
    return 1 if (args.strict and result.warnings) else 0


def _mapping(args: argparse.Namespace) -> int:
    from umdepth.reporting.mapping import mapping_to_yaml

    mapping, where = resolve_mapping(None, args.params, args.overrides, args.artifacts)
    print(f"# {where}\n" + mapping_to_yaml(mapping), end="")  # type: ignore[arg-type]
    return 0


def _published(args: argparse.Namespace) -> int:
    from umdepth.reporting.artifacts import ArtifactStore
    from umdepth.reporting.mapping import ReportMapping
    from umdepth.reporting.published import load_published
    from umdepth.reporting.resolve import resolve_tables
    from umdepth.reporting.tables import render_csv, render_markdown

    tables = resolve_tables(ReportMapping(), ArtifactStore(Path(".")), load_published(), [])
    if args.table:
        tables = [t for t in tables if t.spec.id == args.table]
    print(render_csv(tables) if args.csv else render_markdown(tables, ()), end="")
    return 0


def _check_paper(args: argparse.Namespace) -> int:
    from umdepth.reporting.published import check_against_paper

    tex_path = Path(args.tex)
    if not tex_path.is_file():
        raise FileNotFoundError(f"{tex_path}: paper source not found (pass --tex)")
    errors = check_against_paper(tex_path.read_text(encoding="utf-8"))
    for e in errors:
        print(e)
    print(f"{tex_path}: {'ok, every published number matches' if not errors else f'{len(errors)} difference(s)'}")
    return 1 if errors else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``report`` with subcommands ``build``, ``mapping``, ``published``, ``check-paper``."""
    from umdepth.commands.config_cmd import add_params_args

    rp = subparsers.add_parser("report", help="Tables I-IV and figures from artifacts/ (never typed by hand)")
    sub = rp.add_subparsers(dest="report_command", required=True, metavar="WHAT")

    b = sub.add_parser("build", help="write tables.md/.tex/.csv(/.pdf), metrics.json, figures/*.png and README.md")
    b.add_argument("--artifacts", default="artifacts", help="the artifacts folder (default: artifacts)")
    b.add_argument("--out", default="reports", help="output folder (default: reports)")
    b.add_argument("--mapping", help="a mapping YAML (default: built from the params' report section)")
    b.add_argument("--strict", action="store_true", help="exit 1 when anything is missing or inconsistent")
    add_params_args(b)
    b.set_defaults(func=_build)

    m = sub.add_parser("mapping", help="print the mapping build would use, as YAML")
    m.add_argument(
        "--artifacts",
        default="artifacts",
        help="the artifacts folder the training-curve stages are looked up in (default: artifacts)",
    )
    add_params_args(m)
    m.set_defaults(func=_mapping)

    p = sub.add_parser("published", help="print the paper's published tables (packaged YAML)")
    p.add_argument("--table", choices=("I", "II", "III", "IV"), help="only this table")
    p.add_argument("--csv", action="store_true", help="CSV instead of Markdown")
    p.set_defaults(func=_published)

    c = sub.add_parser("check-paper", help="compare the published YAML with the paper's LaTeX source")
    c.add_argument(
        "--tex",
        default="../shared/paper/um-depth.tex",
        help="the paper's source (default: ../shared/paper/um-depth.tex)",
    )
    c.set_defaults(func=_check_paper)
