"""Re-export of :class:`umdepth.config.scene.SceneConfig` (every knob of the synthetic driving world)."""

from umdepth.config.scene import SceneConfig

__all__ = ["SceneConfig"]
