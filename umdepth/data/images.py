"""Image files: read to RGB uint8, write PNG/JPEG atomically, resize for the scale pyramid.

OpenCV decodes to BGR channel order; every function here takes and returns RGB. Files are read
through ``np.fromfile`` + ``cv2.imdecode`` so a missing file and an undecodable one give different,
clear errors (``cv2.imread`` returns ``None`` for both).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from umdepth.atomic import write_bytes

__all__ = ["ImageError", "read_rgb", "read_png_uint16", "write_image", "resize_image"]


class ImageError(ValueError):
    """An image file is missing, not decodable, or of an unexpected kind."""


def _read_bytes(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: image not found")
    data = np.fromfile(path, dtype=np.uint8)
    if data.size == 0:
        raise ImageError(f"{path}: image file is empty")
    return data


def read_rgb(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a PNG/JPEG as RGB.

    Returns:
        (H, W, 3) uint8 RGB.

    Raises:
        FileNotFoundError: the file does not exist (message names it).
        ImageError: the file is empty, corrupt or not an 8-bit colour/grey image.
    """
    path = Path(path)
    img = cv2.imdecode(_read_bytes(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError(f"{path}: cannot decode image (corrupt, truncated or not a PNG/JPEG)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_png_uint16(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a single-channel 16-bit PNG (e.g. Cityscapes disparity) as (H, W) uint16."""
    path = Path(path)
    img = cv2.imdecode(_read_bytes(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageError(f"{path}: cannot decode image (corrupt, truncated or not a PNG)")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise ImageError(f"{path}: expected a single-channel 16-bit PNG, got {img.dtype} with shape {img.shape}")
    return img


def write_image(
    path: str | os.PathLike[str], image: np.ndarray, *, png_compression: int = 3, jpeg_quality: int = 95
) -> None:
    """Encode ``image`` by the file suffix (``.png``/``.jpg``) and write it atomically.

    Args:
        image: (H, W, 3) uint8 RGB, or (H, W) uint8/uint16 single channel (uint16 only as PNG).
        png_compression: zlib level 0..9 (speed vs size; the pixels are lossless either way).
        jpeg_quality: 0..100.
    """
    path = Path(path)
    arr = np.asarray(image)
    ext = path.suffix.lower()
    if ext not in (".png", ".jpg", ".jpeg"):
        raise ImageError(f"{path}: unsupported image suffix {path.suffix!r} (expected .png or .jpg)")
    if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    elif not (arr.ndim == 2 and arr.dtype in (np.uint8, np.uint16)):
        raise ImageError(f"{path}: expected (H, W, 3) uint8 RGB or (H, W) uint8/uint16, got {arr.dtype} {arr.shape}")
    if arr.dtype == np.uint16 and ext != ".png":
        raise ImageError(f"{path}: 16-bit images can only be written as PNG")
    params = (
        [cv2.IMWRITE_PNG_COMPRESSION, png_compression] if ext == ".png" else [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
    )
    ok, buf = cv2.imencode(ext, arr, params)
    if not ok:
        raise ImageError(f"{path}: OpenCV failed to encode the image")
    write_bytes(path, buf.tobytes())


def resize_image(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize an (H, W[, C]) image to (height, width).

    Shrinking uses area averaging (``INTER_AREA``, antialiased: every source pixel contributes);
    enlarging uses bilinear interpolation. A same-size call returns the input unchanged.
    """
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    interp = cv2.INTER_AREA if height <= h and width <= w else cv2.INTER_LINEAR
    return cv2.resize(image, (width, height), interpolation=interp)
