"""The ``data`` section: where each dataset comes from (real, or the synthetic world)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from umdepth.config.schema import ConfigError, spec
from umdepth.config.synthetic import SyntheticConfig

__all__ = ["KittiRawSource", "OdometrySource", "CityscapesSource", "DataConfig"]


@dataclass(frozen=True)
class KittiRawSource:
    """Where KITTI raw comes from. ``synthetic``: rendered by the prepare stage into its output."""

    source: Literal["synthetic", "real"] = spec("synthetic")
    root: str | None = spec(None, doc="real: the KITTI raw root (holding <date>/ folders)")
    train_split: str | None = spec(
        None, doc="real: monodepth2-format split file for training (e.g. eigen_zhou/train_files.txt)"
    )
    val_split: str | None = spec(None, doc="real: split file for validation")
    test_split: str | None = spec(None, doc="real: split file for testing (e.g. eigen/test_files.txt)")
    img_ext: Literal["png", "jpg"] = spec("png")

    def validate(self) -> None:
        if self.source == "real":
            for key in ("root", "train_split", "val_split", "test_split"):
                if not getattr(self, key):
                    raise ConfigError(f'{key}: required when source is "real" (expected a path), got null')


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
    test_split_file: str | None = spec(
        None, doc="real: ManyDepth-format test list (<city> <city>_<seq>_<frame>), e.g. cityscapes/test_files.txt"
    )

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
