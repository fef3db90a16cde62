"""A procedurally rendered driving world whose ground truth we own (no external assets).

``make_drive(scene, rig, num_frames, seed)`` builds a deterministic drive: a road with turns and
speed changes, textured ground, markings, sidewalks, facades (some plain), street furniture,
parked and independently moving vehicles (oncoming, overtaking, crossing, and ones moving at the
ego's own speed), a texture-less sky at infinity. ``Drive.render`` gives a camera frame with dense
depth, sky / dynamic / texture-less / instance masks; ``Drive.lidar`` a 64-beam scan of the same
world; ``Drive.flow`` the true optical flow. ``Rig`` holds KITTI-style calibration.
"""

from __future__ import annotations

from umdepth.lazy import lazy_exports

# Lazy exports: a module that reads the world's sidecars (``umdepth.data.synthetic.truth``) imports this
# package first; eager imports here would make the whole renderer a code dependency of every stage that
# reads prepared data, so editing the world would re-run them even where the prepared data is unchanged.
_EXPORTS = {
    "Rig": "rig",
    "CAMERAS": "rig",
    "SENSORS": "scene",
    "SceneConfig": "scene",
    "Drive": "scene",
    "Frame": "scene",
    "make_drive": "scene",
}
__all__ = list(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
