"""Typed, validated config sections: the machinery behind ``umdepth.config``.

A section is a frozen dataclass whose fields carry their type annotation and, optionally, bounds
and choices declared with :func:`spec`. :func:`from_dict` builds a section from the plain mapping
read from ``params.yaml`` and fails on the first problem with the dotted key path, the bad value
and what was expected, e.g.::

    data.synthetic.frames_per_drive: expected int >= 3, got "ten"

:func:`collect_errors` walks every section instead and returns all such messages (``umdepth config check``).

Supported annotations: ``int``, ``float``, ``bool``, ``str``, ``Literal[...]``, ``X | None``,
``tuple[X, ...]``, ``tuple[X, Y]``, ``dict[str, X]`` and nested section dataclasses.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

__all__ = ["ConfigError", "spec", "from_dict", "collect_errors", "to_dict", "replace_path", "deep_merge"]

T = TypeVar("T")
_MISSING = dataclasses.MISSING


class ConfigError(ValueError):
    """A params value is missing, unknown, of the wrong type or out of range."""


def spec(
    default: Any = _MISSING,
    *,
    min: float | None = None,  # noqa: A002 - reads naturally at the call site
    max: float | None = None,  # noqa: A002
    min_exclusive: bool = False,
    choices: tuple[Any, ...] | None = None,
    doc: str = "",
    default_factory: Any = _MISSING,
) -> Any:
    """A dataclass field with validation metadata (bounds are inclusive unless ``min_exclusive``)."""
    meta = {"min": min, "max": max, "min_exclusive": min_exclusive, "choices": choices, "doc": doc}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _fmt(value: Any) -> str:
    return f'"{value}"' if isinstance(value, str) else repr(value)


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(_fmt(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if tp is type(None):
        return "null"
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return f"list of {len(args)} [" + ", ".join(_type_name(a) for a in args) + "]"
    if origin is dict:
        return f"mapping of {_type_name(get_args(tp)[1])}"
    if dataclasses.is_dataclass(tp):
        return f"mapping ({tp.__name__})"
    return getattr(tp, "__name__", str(tp))


def _bounds_text(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("min") is not None:
        parts.append((">" if meta.get("min_exclusive") else ">=") + f" {meta['min']}")
    if meta.get("max") is not None:
        parts.append(f"<= {meta['max']}")
    return " and ".join(parts)


class _Invalid:
    """The value of a section (or of a list / mapping of sections) whose errors were collected."""

    def __repr__(self) -> str:
        return "<invalid>"


_INVALID: Any = _Invalid()


def _convert(value: Any, tp: Any, path: str, errors: list[str] | None = None) -> Any:
    """``value`` as ``tp``; with ``errors``, problems inside nested sections are appended there (see
    :func:`collect_errors`) and the section's value is ``_INVALID``; a problem of ``value`` itself always raises.
    """
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1 and errors is not None:  # ``X | None``: X's own errors, not the union's
            return _convert(value, options[0], path, errors)
        for arg in options:
            try:
                return _convert(value, arg, path)
            except ConfigError:
                pass
        raise ConfigError(f"{path}: expected {_type_name(tp)}, got {_fmt(value)}")
    if origin is Literal:
        if any(a == value and type(a) is type(value) for a in get_args(tp)):
            return value
        raise ConfigError(f"{path}: expected {_type_name(tp)}, got {_fmt(value)}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected {_type_name(tp)}, got {_fmt(value)}")
        return _from_dict(tp, value, path, errors)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected {_type_name(tp)}, got {_fmt(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            items = [(v, args[0]) for v in value]
        elif len(value) != len(args):
            raise ConfigError(f"{path}: expected {_type_name(tp)}, got {len(value)} items {_fmt(list(value))}")
        else:
            items = list(zip(value, args))
        out = _each(((f"{path}[{i}]", v, a) for i, (v, a) in enumerate(items)), errors)
        return _INVALID if any(v is _INVALID for v in out) else tuple(out)
    if origin is dict:
        key_tp, val_tp = get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected {_type_name(tp)}, got {_fmt(value)}")
        out = _each(((f"{path}.{k}", v, val_tp) for k, v in value.items()), errors)
        return _INVALID if any(v is _INVALID for v in out) else dict(zip(map(str, value), out))
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{path}: expected bool (true/false), got {_fmt(value)}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{path}: expected int, got {_fmt(value)}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{path}: expected float, got {_fmt(value)}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{path}: expected str, got {_fmt(value)}")
    raise TypeError(f"{path}: unsupported annotation {tp!r} in a config section")


def _each(items: Any, errors: list[str] | None) -> list[Any]:
    """Convert ``(path, value, type)`` items; with ``errors``, a bad item is recorded and the others still checked."""
    out = []
    for path, value, tp in items:
        try:
            out.append(_convert(value, tp, path, errors))
        except ConfigError as exc:
            if errors is None:
                raise
            errors.append(str(exc))
            out.append(_INVALID)
    return out


def _check(value: Any, tp: Any, meta: Mapping[str, Any], path: str) -> None:
    bounds = _bounds_text(meta)
    expect = f"{_type_name(tp)} {bounds}".strip()
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{path}: expected one of {', '.join(_fmt(c) for c in choices)}, got {_fmt(value)}")
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        lo, hi = meta.get("min"), meta.get("max")
        if lo is not None and (v < lo or (meta.get("min_exclusive") and v == lo)):
            raise ConfigError(f"{path}: expected {expect}, got {_fmt(value)}")
        if hi is not None and v > hi:
            raise ConfigError(f"{path}: expected {expect}, got {_fmt(value)}")


def from_dict(cls: type[T], data: Mapping[str, Any] | None, path: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``data``; missing keys take the field defaults.

    Raises:
        ConfigError: on the first unknown key, missing required key, wrong type or value out of
            range; the message starts with the dotted key path (:func:`collect_errors` lists them all).
    """
    return _from_dict(cls, data, path, None)


def collect_errors(cls: type, data: Mapping[str, Any] | None, path: str = "") -> list[str]:
    """Every problem :func:`from_dict` would raise for ``data``, one message each, in field order.

    Each section is checked independently: an unknown key, a wrong type and a value out of range in
    three sections give three messages. A section's ``validate`` hook runs only once its own fields
    are valid (it needs the built section), so cross-field messages follow the field messages they
    do not depend on.
    """
    errors: list[str] = []
    try:
        _from_dict(cls, data, path, errors)
    except ConfigError as exc:  # the root itself is not a mapping
        errors.append(str(exc))
    return errors


def _from_dict(cls: type[T], data: Mapping[str, Any] | None, path: str, errors: list[str] | None) -> T:
    data = {} if data is None else data
    prefix = f"{path}." if path else ""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or '<root>'}: expected a mapping ({cls.__name__}), got {_fmt(data)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    failed = False
    known = ", ".join(sorted(fields))
    for key in sorted(set(data) - set(fields), key=str):
        message = f"{prefix}{key}: unknown key (known keys of {path or '<root>'}: {known})"
        if errors is None:
            raise ConfigError(message)
        errors.append(message)
        failed = True
    kwargs: dict[str, Any] = {}
    for name, fld in fields.items():
        key_path = f"{prefix}{name}"
        try:
            if name in data:
                value = _convert(data[name], hints[name], key_path, errors)
                if value is not _INVALID:
                    _check(value, hints[name], fld.metadata, key_path)
            elif fld.default is not _MISSING:
                value = fld.default
            elif fld.default_factory is not _MISSING:  # type: ignore[misc]
                value = fld.default_factory()  # type: ignore[misc]
            else:
                raise ConfigError(f"{key_path}: required key is missing (expected {_type_name(hints[name])})")
        except ConfigError as exc:
            if errors is None:
                raise
            errors.append(str(exc))
            value = _INVALID
        failed = failed or value is _INVALID
        kwargs[name] = value
    if failed:
        return _INVALID
    obj = cls(**kwargs)
    post = getattr(obj, "validate", None)
    if callable(post):
        try:
            post()
        except ConfigError as exc:
            if errors is None:
                raise ConfigError(f"{prefix}{exc}") from None
            errors.append(f"{prefix}{exc}")
            return _INVALID
    return obj


def to_dict(obj: Any) -> Any:
    """Plain YAML/JSON-ready mapping of a section (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def deep_merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``: mappings merge key by key, anything else (lists included) is replaced."""
    out = dict(base)
    for key, value in top.items():
        both = isinstance(value, Mapping) and isinstance(out.get(key), Mapping)
        out[key] = deep_merge(out[key], value) if both else value
    return out


def replace_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data[a][b][c] = value`` for ``dotted == "a.b.c"`` (creating mappings on the way)."""
    node = data
    keys = dotted.split(".")
    for key in keys[:-1]:
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{dotted}: cannot descend into {key!r}, it holds {_fmt(child)}")
        node = child
    node[keys[-1]] = value
