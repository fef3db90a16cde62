"""``params.yaml`` parsed once into frozen dataclasses.

``params.yaml`` is the single source of truth for every knob, and it is always complete: the
dataclass defaults below are the embedded default, and a *profile* (``profiles/<name>.yaml``, an
overlay on those defaults: ``smoke`` for CI, ``paper`` for the paper's datasets, resolutions and
architectures) is switched by one command, ``umdepth config apply-profile NAME``, which rewrites
``params.yaml`` with every value explicit and documented. DVC therefore sees every value, and
``dvc exp run -S key=value`` works on any profile. Every section is validated by
:mod:`umdepth.schema`: unknown keys, wrong types and out-of-range values fail with the dotted key
path, the bad value and what was expected.

Stages receive only their section (``params.data.kitti_raw``, ...), never this module's globals.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import yaml

from umdepth.data.synthetic.config import SyntheticConfig
from umdepth.schema import ConfigError, from_dict, replace_path, spec, to_dict
from umdepth.tracking import TrackingConfig

__all__ = [
    "Params",
    "DataConfig",
    "KittiRawSource",
    "OdometrySource",
    "CityscapesSource",
    "load_params",
    "load_raw_params",
    "profile_params",
    "apply_profile",
    "render_params_yaml",
    "available_profiles",
    "ConfigError",
    "PROFILE_DIR",
]

PROFILE_DIR = "profiles"
DEFAULT_PROFILE = "embedded"


@dataclass(frozen=True)
class KittiRawSource:
    """Where KITTI raw comes from. ``synthetic``: rendered by the prepare stage into its output."""

    source: Literal["synthetic", "real"] = spec("synthetic")
    root: str | None = spec(None, doc="real: the KITTI raw root (holding <date>/ folders)")
    train_split: str | None = spec(None, doc="real: monodepth2-format split file for training (e.g. eigen_zhou/train_files.txt)")
    val_split: str | None = spec(None, doc="real: split file for validation")
    test_split: str | None = spec(None, doc="real: split file for testing (e.g. eigen/test_files.txt)")
    img_ext: Literal["png", "jpg"] = spec("png")

    def validate(self) -> None:
        if self.source == "real":
            for key in ("root", "train_split", "val_split", "test_split"):
                if not getattr(self, key):
                    raise ConfigError(f"{key}: required when source is \"real\" (expected a path), got null")


@dataclass(frozen=True)
class OdometrySource:
    source: Literal["synthetic", "real"] = spec("synthetic")
    root: str | None = spec(None, doc="real: the KITTI Odometry root (holding sequences/ and poses/)")
    train_sequences: tuple[int, ...] = spec((0, 1, 2, 3, 4, 5, 6, 7, 8), min=0, max=21)
    test_sequences: tuple[int, ...] = spec((9, 10), min=0, max=21)
    img_ext: Literal["png", "jpg"] = spec("png")

    def validate(self) -> None:
        if self.source == "real" and not self.root:
            raise ConfigError('root: required when source is "real" (expected a path), got null')
        overlap = sorted(set(self.train_sequences) & set(self.test_sequences))
        if overlap:
            raise ConfigError(f"test_sequences: expected no overlap with train_sequences, got shared {overlap}")


@dataclass(frozen=True)
class CityscapesSource:
    source: Literal["synthetic", "real"] = spec("synthetic")
    root: str | None = spec(None, doc="real: the Cityscapes root (holding leftImg8bit_sequence/, camera/, disparity/)")
    train_split: str = spec("train", doc="folder split of leftImg8bit_sequence/ used for training")
    test_split: str = spec("test", doc="folder split holding the evaluation images (camera/, disparity/)")
    test_split_file: str | None = spec(None, doc="real: ManyDepth-format test list (<city> <city>_<seq>_<frame>), e.g. cityscapes/test_files.txt")

    def validate(self) -> None:
        if self.source == "real":
            for key in ("root", "test_split_file"):
                if not getattr(self, key):
                    raise ConfigError(f'{key}: required when source is "real" (expected a path), got null')


@dataclass(frozen=True)
class DataConfig:
    kitti_raw: KittiRawSource = spec(default_factory=KittiRawSource)
    odometry: OdometrySource = spec(default_factory=OdometrySource)
    cityscapes: CityscapesSource = spec(default_factory=CityscapesSource)
    synthetic: SyntheticConfig = spec(default_factory=SyntheticConfig)


@dataclass(frozen=True)
class Params:
    profile: str = spec(DEFAULT_PROFILE, doc="the profile this file was generated from (umdepth config apply-profile NAME)")
    data: DataConfig = spec(default_factory=DataConfig)
    tracking: TrackingConfig = spec(default_factory=TrackingConfig)

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def parse_override(text: str) -> tuple[str, Any]:
    """``"a.b=3"`` -> ``("a.b", 3)``; the value is parsed as YAML (``null``, lists, numbers)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected KEY.PATH=VALUE")
    key, raw = text.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"override {text!r}: value is not valid YAML ({exc})") from None


def load_raw_params(path: str | os.PathLike[str] = "params.yaml", overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The plain mapping of ``params.yaml`` with ``overrides`` applied, not yet validated."""
    data = _read_yaml(Path(path))
    for text in overrides:
        key, value = parse_override(text)
        replace_path(data, key, value)
    return data


def load_params(path: str | os.PathLike[str] = "params.yaml", overrides: Sequence[str] = ()) -> Params:
    """Parse ``params.yaml`` (+ ``KEY=VALUE`` overrides) into :class:`Params`.

    Raises:
        ConfigError: with the dotted key path, the bad value and what was expected.
    """
    where = str(path)
    try:
        return from_dict(Params, load_raw_params(path, overrides))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def profile_dir(params_path: str | os.PathLike[str] = "params.yaml") -> Path:
    """``profiles/`` beside the params file, else the repository's."""
    beside = Path(params_path).resolve().parent / PROFILE_DIR
    if beside.is_dir():
        return beside
    from umdepth.paths import repo_root

    return repo_root() / PROFILE_DIR


def available_profiles(params_path: str | os.PathLike[str] = "params.yaml") -> list[str]:
    return sorted({DEFAULT_PROFILE, *(p.stem for p in profile_dir(params_path).glob("*.yaml"))})


def profile_params(name: str, params_path: str | os.PathLike[str] = "params.yaml", overrides: Sequence[str] = ()) -> Params:
    """The params of profile ``name``: the embedded defaults with ``profiles/<name>.yaml`` on top."""
    overlay_path = profile_dir(params_path) / f"{name}.yaml"
    if overlay_path.is_file():
        data = _read_yaml(overlay_path)
    elif name == DEFAULT_PROFILE:
        data = {}
    else:
        raise ConfigError(f"profile: no overlay {overlay_path} (available: {', '.join(available_profiles(params_path))}), got \"{name}\"")
    data["profile"] = name
    for text in overrides:
        key, value = parse_override(text)
        replace_path(data, key, value)
    try:
        return from_dict(Params, data)
    except ConfigError as exc:
        raise ConfigError(f"{overlay_path}: {exc}") from None


def _emit(obj: Any, indent: int, lines: list[str]) -> None:
    pad = "  " * indent
    for fld in dataclasses.fields(obj):
        value = getattr(obj, fld.name)
        doc = fld.metadata.get("doc", "") if fld.metadata else ""
        if dataclasses.is_dataclass(value):
            if doc:
                lines.append(f"{pad}# {doc}")
            lines.append(f"{pad}{fld.name}:")
            _emit(value, indent + 1, lines)
            continue
        text = yaml.safe_dump(to_dict(value), default_flow_style=True, width=10_000).strip()
        if text.endswith("\n..."):
            text = text[: -len("\n...")]
        text = text.removesuffix("...").strip()
        lines.append(f"{pad}{fld.name}: {text}" + (f"  # {doc}" if doc else ""))


def render_params_yaml(params: Params) -> str:
    """``params.yaml`` text for ``params``: every knob explicit, each with its documentation."""
    lines = [
        "# umdepth params: the single source of truth for every knob (parsed by umdepth.config).",
        f"# Generated by `umdepth config apply-profile {params.profile}`; edit freely or use `dvc exp run -S key=value`.",
        "# Unknown keys, wrong types and out-of-range values are errors naming the dotted key.",
    ]
    _emit(params, 0, lines)
    return "\n".join(lines) + "\n"


def apply_profile(name: str, params_path: str | os.PathLike[str] = "params.yaml") -> Params:
    """Write the complete params of profile ``name`` to ``params_path`` (atomically)."""
    from umdepth.atomic import write_text

    params = profile_params(name, params_path)
    text = render_params_yaml(params)
    if from_dict(Params, yaml.safe_load(text)) != params:  # the emitter must round-trip exactly
        raise RuntimeError("internal error: rendered params.yaml does not parse back to the same params")
    write_text(params_path, text)
    return params
