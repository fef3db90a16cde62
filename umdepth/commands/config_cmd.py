"""``umdepth config show|check|profiles|apply-profile``: inspect and switch the params."""

from __future__ import annotations

import argparse
import json

import yaml


def add_params_args(p: argparse.ArgumentParser) -> None:
    """The params options every params-reading command shares."""
    p.add_argument("--params", default="params.yaml", help="params file (default: params.yaml)")
    p.add_argument(
        "-S",
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a param for this call only (repeatable)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="show, check or switch the params (params.yaml is the single source of truth)")
    p.add_argument("action", choices=("show", "check", "profiles", "apply-profile"))
    p.add_argument(
        "profile",
        nargs="?",
        help="with apply-profile: the profile to write into params.yaml (see `umdepth config profiles`)",
    )
    p.add_argument("--json", action="store_true", help="show: print JSON instead of YAML")
    add_params_args(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from umdepth.config import apply_profile, available_profiles, load_params
    from umdepth.schema import ConfigError

    if args.action == "profiles":
        print("\n".join(available_profiles(args.params)))
        return 0
    if args.action == "apply-profile":
        if not args.profile:
            raise ConfigError(
                f"apply-profile needs a profile name (available: {', '.join(available_profiles(args.params))})"
            )
        params = apply_profile(args.profile, args.params)
        print(f"{args.params}: now profile {params.profile} (review with `git diff {args.params}`; run `dvc repro`)")
        return 0
    params = load_params(args.params, args.overrides)
    if args.action == "check":
        print(f"{args.params}: ok (profile {params.profile})")
        return 0
    data = params.to_dict()
    print(json.dumps(data, indent=2) if args.json else yaml.safe_dump(data, sort_keys=False), end="")
    return 0
