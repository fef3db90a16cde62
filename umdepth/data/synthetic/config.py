"""Re-export of :mod:`umdepth.config.synthetic` (layout sizes of the synthetic world)."""

from umdepth.config.synthetic import (
    SyntheticCityscapesConfig,
    SyntheticConfig,
    SyntheticKittiRawConfig,
    SyntheticOdometryConfig,
)

__all__ = ["SyntheticKittiRawConfig", "SyntheticOdometryConfig", "SyntheticCityscapesConfig", "SyntheticConfig"]
