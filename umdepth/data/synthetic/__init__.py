"""A procedurally rendered driving world whose ground truth we own (no external assets).

``make_drive(scene, rig, num_frames, seed)`` builds a deterministic drive: a road with turns and
speed changes, textured ground, markings, sidewalks, facades (some plain), street furniture,
parked and independently moving vehicles (oncoming, overtaking, crossing, and ones moving at the
ego's own speed), a texture-less sky at infinity. ``Drive.render`` gives a camera frame with dense
depth, sky / dynamic / texture-less / instance masks; ``Drive.lidar`` a 64-beam scan of the same
world; ``Drive.flow`` the true optical flow. ``Rig`` holds KITTI-style calibration.
"""

from umdepth.data.synthetic.rig import CAMERAS, Rig
from umdepth.data.synthetic.scene import SENSORS, Drive, Frame, SceneConfig, make_drive

__all__ = ["Rig", "CAMERAS", "SENSORS", "SceneConfig", "Drive", "Frame", "make_drive"]
