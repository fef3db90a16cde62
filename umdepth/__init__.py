"""umdepth: reproducibility and benchmark harness for UM-Depth.

Tensor conventions (documented once, used everywhere):
- images are float tensors in [0, 1], shape (B, 3, H, W);
- depth and disparity maps are (B, 1, H, W); depth in metres (up to the scale of the training signal);
- a pose ``T_target_from_source`` maps homogeneous points in the source camera frame to the target
  camera frame (4x4, right-handed camera frame: x right, y down, z forward);
- dataset items use monodepth2-style tuple keys: ``("color", frame_id, scale)``,
  ``("color_aug", frame_id, scale)``, ``("K", scale)``, ``("inv_K", scale)``; frame ids are
  offsets relative to the target frame (0, -1, +1, ...), scale s means resolution / 2**s.
"""

__version__ = "0.1.0"
