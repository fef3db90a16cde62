"""``umdepth config show|check|profiles|apply-profile``: inspect and switch the params."""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import Any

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
    p = sub.add_parser(
        "config", help="show, check, document or switch the params (params.yaml is the single source of truth)"
    )
    p.add_argument("action", choices=("show", "check", "doc", "profiles", "apply-profile"))
    p.add_argument(
        "name",
        nargs="?",
        metavar="KEY|PROFILE",
        help="with show: the dotted key to print (e.g. tracking.experiment; default: everything); "
        "with apply-profile: the profile to write into params.yaml (see `umdepth config profiles`)",
    )
    p.add_argument("--json", action="store_true", help="show: print JSON instead of YAML")
    add_params_args(p)
    p.set_defaults(func=_run)


def lookup(params: Any, dotted: str, where: str = "params") -> tuple[Any, str]:
    """The value of the dotted key ``dotted`` in ``params`` and its documentation ("" when it has none).

    Raises:
        ConfigError: a part of the key does not exist; names the key and lists the valid keys at that level.
    """
    from umdepth.config import ConfigError

    value, doc, walked = params, "", []
    for part in dotted.split("."):
        if dataclasses.is_dataclass(value):
            fields = {f.name: f for f in dataclasses.fields(value)}
            if part in fields:
                value, doc = getattr(value, part), fields[part].metadata.get("doc", "")
                walked.append(part)
                continue
            keys = sorted(fields)
        elif isinstance(value, dict):
            if part in value:
                value, doc = value[part], ""
                walked.append(part)
                continue
            keys = sorted(map(str, value))
        else:
            keys = []
        level = ".".join(walked) or "<root>"
        valid = f"keys of {level}: {', '.join(keys)}" if keys else f"{level} is a value, it has no keys"
        raise ConfigError(f"{where}: {dotted}: unknown key {part!r} ({valid})")
    return value, doc


def _check_all(args: argparse.Namespace) -> int:
    """Print every error of the params file on its own line (status 1), else one ok line."""
    import sys

    from umdepth.config import Params, load_params, load_raw_params, merge_onto_defaults
    from umdepth.config.schema import collect_errors

    errors = collect_errors(Params, merge_onto_defaults(Params, load_raw_params(args.params, args.overrides)))
    if errors:
        for message in errors:
            print(f"{args.params}: {message}", file=sys.stderr)
        print(f"{args.params}: {len(errors)} error(s)", file=sys.stderr)
        return 1
    params = load_params(args.params, args.overrides)
    print(f"{args.params}: ok (profile {params.profile})")
    return 0


def _run(args: argparse.Namespace) -> int:
    from umdepth.config import apply_profile, available_profiles, load_params
    from umdepth.schema import ConfigError

    if args.action == "profiles":
        print("\n".join(available_profiles(args.params)))
        return 0
    if args.action == "apply-profile":
        if not args.name:
            raise ConfigError(
                f"apply-profile needs a profile name (available: {', '.join(available_profiles(args.params))})"
            )
        params = apply_profile(args.name, args.params)
        print(f"{args.params}: now profile {params.profile} (review with `git diff {args.params}`; run `dvc repro`)")
        return 0
    if args.action == "check":
        return _check_all(args)
    params = load_params(args.params, args.overrides)
    if args.action == "doc":  # docs/params.md: every key, its value in this params file and its meaning
        from umdepth.config import render_params_doc

        print(render_params_doc(params), end="")
        return 0
    if not args.name:
        data = params.to_dict()
        print(json.dumps(data, indent=2) if args.json else yaml.safe_dump(data, sort_keys=False), end="")
        return 0
    from umdepth.schema import to_dict

    value, doc = lookup(params, args.name, args.params)
    if args.json:
        print(json.dumps(to_dict(value), indent=2))
        return 0
    if doc:
        print(f"# {doc}")
    print(yaml.safe_dump({args.name: to_dict(value)}, sort_keys=False), end="")
    return 0
