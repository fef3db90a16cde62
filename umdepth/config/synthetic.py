"""Layout sizes of the synthetic world written in the real datasets' layouts (embedded CPU default).

The embedded default renders about 1,900 images and 320 LiDAR scans:

- KITTI raw: 2 dates x 4 drives x 40 frames at 416x128, stereo (640 images), LiDAR for every frame,
  sidecar truth for the 2 test drives;
- KITTI Odometry: sequences 00-08 x 60 frames + 09, 10 x 160 frames at 416x128, left camera (860 images);
- Cityscapes: (2 train + 1 val + 1 test cities) x 3 snippets x 30 frames at 512x256 (360 images).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from umdepth.config.scene import SceneConfig
from umdepth.config.schema import ConfigError, spec

__all__ = [
    "SyntheticKittiRawConfig",
    "SyntheticOdometryConfig",
    "SyntheticCityscapesConfig",
    "SyntheticConfig",
]


@dataclass(frozen=True)
class SyntheticKittiRawConfig:
    """KITTI raw drives (``<date>/<date>_drive_<NNNN>_sync``) and the monodepth2 splits over them."""

    dates: tuple[str, ...] = spec(("2011_09_26", "2011_09_30"), doc="date folders (YYYY_MM_DD)")
    drives_per_date: int = spec(4, min=1, max=99, doc="drives per date")
    frames_per_drive: int = spec(40, min=3, max=10000, doc="frames per drive (first and last lack neighbours)")
    width: int = spec(416, min=32, max=4096, doc="image width in pixels")
    height: int = spec(128, min=16, max=2048, doc="image height in pixels")
    fps: float = spec(10.0, min=1.0, max=100.0, doc="frame rate (KITTI: 10 Hz)")
    test_drives: int = spec(2, min=1, doc="drives held out as the test split (the last drive of each date first)")
    val_fraction: float = spec(0.1, min=0.0, max=0.5, doc="fraction of the training frames moved to val")
    stereo: bool = spec(True, doc="also render image_03 (the right camera)")
    lidar: Literal["all", "test", "none"] = spec("all", doc="drives whose velodyne scans are written")
    truth: Literal["all", "test"] = spec(
        "test", doc="drives whose sidecar truth is written (test: what the evaluation reads)"
    )
    truth_flow: bool = spec(True, doc="store flow to the previous frame in the sidecar truth")
    test_frame_step: int = spec(1, min=1, doc="every n-th interior frame of a test drive enters test_files.txt")

    def validate(self) -> None:
        if not self.dates:
            raise ConfigError("dates: expected at least one date")
        for d in self.dates:
            parts = d.split("_")
            if len(parts) != 3 or not all(p.isdigit() for p in parts) or [len(p) for p in parts] != [4, 2, 2]:
                raise ConfigError(f"dates: expected YYYY_MM_DD, got {d!r}")
        if len(set(self.dates)) != len(self.dates):
            raise ConfigError(f"dates: repeated date in {list(self.dates)}")
        if self.test_drives >= len(self.dates) * self.drives_per_date:
            raise ConfigError(
                f"test_drives: expected fewer than the {len(self.dates) * self.drives_per_date} drives, got "
                f"{self.test_drives}"
            )


@dataclass(frozen=True)
class SyntheticOdometryConfig:
    """KITTI Odometry sequences 00-10 (00-08 train, 09-10 test, the paper's split)."""

    train_frames: int = spec(60, min=3, max=100000, doc="frames of each of sequences 00-08")
    test_frames: int = spec(160, min=3, max=100000, doc="frames of sequences 09 and 10")
    min_test_path_m: float = spec(
        110.0, min=0.0, doc="09/10 must drive at least this far (devkit segments start at 100 m)"
    )
    width: int = spec(416, min=32, max=4096, doc="image width in pixels")
    height: int = spec(128, min=16, max=2048, doc="image height in pixels")
    fps: float = spec(10.0, min=1.0, max=100.0, doc="frame rate (KITTI: 10 Hz)")
    stereo: bool = spec(False, doc="also render image_3 (the right camera)")


@dataclass(frozen=True)
class SyntheticCityscapesConfig:
    """Cityscapes-like 30-frame snippets with the annotated frame's camera/disparity files."""

    train_cities: tuple[str, ...] = spec(("aachen", "bochum"), doc="cities of the train split")
    val_cities: tuple[str, ...] = spec(("frankfurt",), doc="cities of the val split")
    test_cities: tuple[str, ...] = spec(("berlin",), doc="cities of the test split")
    sequences_per_city: int = spec(3, min=1, max=999, doc="snippets per city")
    frames_per_sequence: int = spec(30, min=3, max=1000, doc="frames per snippet (Cityscapes: 30)")
    annotated_frame: int = spec(19, min=0, doc="index of the annotated frame in a snippet (Cityscapes: 19, the 20th)")
    width: int = spec(512, min=32, max=4096, doc="image width (Cityscapes is 2:1)")
    height: int = spec(256, min=16, max=2048, doc="image height")
    fps: float = spec(17.0, min=1.0, max=100.0, doc="frame rate (Cityscapes: 17 Hz)")
    truth: Literal["annotated", "all"] = spec("annotated", doc="frames whose sidecar truth is written")

    def validate(self) -> None:
        if self.width != 2 * self.height:
            raise ConfigError(f"width: expected 2 x height = {2 * self.height} (Cityscapes is 2:1), got {self.width}")
        if self.annotated_frame >= self.frames_per_sequence:
            raise ConfigError(
                f"annotated_frame: expected < frames_per_sequence ({self.frames_per_sequence}), got "
                f"{self.annotated_frame}"
            )
        cities = self.train_cities + self.val_cities + self.test_cities
        if not self.test_cities or not self.train_cities:
            raise ConfigError("test_cities: train and test splits need at least one city each")
        if len(set(cities)) != len(cities):
            raise ConfigError(f"test_cities: a city appears in two splits: {list(cities)}")
        for c in cities:
            if not c or not c.replace("-", "").isalpha() or c != c.lower():
                raise ConfigError(f"train_cities: city names are lower-case letters (and '-'), got {c!r}")


@dataclass(frozen=True)
class SyntheticConfig:
    """The whole synthetic world: one seed, one scene, three layouts."""

    seed: int = spec(0, min=0, doc="master seed; every drive derives its own from it")
    scene: SceneConfig = field(default_factory=SceneConfig)
    kitti_raw: SyntheticKittiRawConfig = field(default_factory=SyntheticKittiRawConfig)
    odometry: SyntheticOdometryConfig = field(default_factory=SyntheticOdometryConfig)
    cityscapes: SyntheticCityscapesConfig = field(default_factory=SyntheticCityscapesConfig)
    workers: int = spec(2, min=0, max=64, doc="render processes (0 or 1: in this process)")
