"""Learnable networks: encoders (ResNet, GroupMamba), the selective scan, and weight loading.

Kept import-light: submodules are imported where used (``umdepth.models.encoders``,
``umdepth.models.scan``, ``umdepth.models.weights``).
"""
