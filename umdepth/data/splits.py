"""Split files: which frames a dataset item is built from.

KITTI raw (monodepth2 format), one item per line::

    2011_09_26/2011_09_26_drive_0002_sync 0000000069 l

``<folder> <frame> <side>``: the drive folder relative to the raw root, the frame index (an integer;
``eigen/test_files.txt`` writes it as 10 digits, ``eigen_zhou/train_files.txt`` unpadded) and the camera
(``l`` = ``image_02``, ``r`` = ``image_03``).

Cityscapes (ManyDepth format), one item per line::

    leverkusen leverkusen_000039_000019

``<city> <city>_<sequence:06d>_<frame:06d>``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterable, Literal, NamedTuple, Sequence

from umdepth.atomic import write_text

__all__ = [
    "SplitError",
    "SplitLine",
    "CityscapesSplitLine",
    "parse_split_line",
    "format_split_line",
    "read_split",
    "write_split",
    "parse_cityscapes_split_line",
    "format_cityscapes_split_line",
    "read_cityscapes_split",
    "write_cityscapes_split",
    "SIDE_TO_CAMERA",
]

SIDE_TO_CAMERA = {"l": "image_02", "r": "image_03"}

_CITYSCAPES_NAME = re.compile(r"^(?P<city>[A-Za-z][A-Za-z_\-]*?)_(?P<seq>\d{6})_(?P<frame>\d{6})$")


class SplitError(ValueError):
    """A split file is missing or a line of it is malformed; the message names file and line."""


class SplitLine(NamedTuple):
    """One KITTI-style item: drive folder, frame index, side (``l`` or ``r``)."""

    folder: str
    frame: int
    side: Literal["l", "r"]


class CityscapesSplitLine(NamedTuple):
    """One Cityscapes item: city, sequence number, frame number."""

    city: str
    seq: int
    frame: int

    @property
    def name(self) -> str:
        """``<city>_<seq:06d>_<frame:06d>``, the file-name stem Cityscapes uses."""
        return f"{self.city}_{self.seq:06d}_{self.frame:06d}"


def parse_split_line(text: str, where: str = "<split line>") -> SplitLine:
    """Parse ``<folder> <frame> <side>``; ``where`` names the file and line in errors."""
    fields = text.split()
    if len(fields) != 3:
        raise SplitError(f"{where}: expected '<folder> <frame> <l|r>', got {len(fields)} fields: {text.strip()[:80]!r}")
    folder, frame_text, side = fields
    if not frame_text.isdigit():
        raise SplitError(f"{where}: frame must be a non-negative integer, got {frame_text!r}")
    if side not in ("l", "r"):
        raise SplitError(f"{where}: side must be 'l' or 'r', got {side!r}")
    return SplitLine(folder, int(frame_text), side)  # type: ignore[arg-type]


def format_split_line(line: SplitLine, frame_digits: int = 0) -> str:
    """``<folder> <frame> <side>`` with the frame zero-padded to ``frame_digits`` (0 = unpadded)."""
    return (
        f"{line.folder} {line.frame:0{frame_digits}d} {line.side}"
        if frame_digits
        else f"{line.folder} {line.frame} {line.side}"
    )


def _read_lines(path: Path) -> Iterable[tuple[int, str]]:
    if not path.is_file():
        raise SplitError(f"{path}: split file not found")
    with open(path, encoding="utf-8") as fh:
        for lineno, text in enumerate(fh, start=1):
            if text.strip():
                yield lineno, text


def read_split(path: str | os.PathLike[str]) -> list[SplitLine]:
    """Read a monodepth2 split file (blank lines are skipped).

    Raises:
        SplitError: the file is missing, empty, or a line is malformed (file and line number named).
    """
    path = Path(path)
    lines = [parse_split_line(text, f"{path}:{lineno}") for lineno, text in _read_lines(path)]
    if not lines:
        raise SplitError(f"{path}: split file holds no lines")
    return lines


def write_split(path: str | os.PathLike[str], lines: Sequence[SplitLine], *, frame_digits: int = 0) -> None:
    """Write a monodepth2 split file atomically (``frame_digits=10`` as ``eigen/test_files.txt``)."""
    write_text(path, "".join(format_split_line(line, frame_digits) + "\n" for line in lines))


def parse_cityscapes_split_line(text: str, where: str = "<split line>") -> CityscapesSplitLine:
    """Parse ``<city> <city>_<seq:06d>_<frame:06d>``."""
    fields = text.split()
    if len(fields) != 2:
        raise SplitError(
            f"{where}: expected '<city> <city>_<seq>_<frame>', got {len(fields)} fields: {text.strip()[:80]!r}"
        )
    city, name = fields
    m = _CITYSCAPES_NAME.match(name)
    if m is None or m["city"] != city:
        raise SplitError(f"{where}: expected '{city}_<6 digits>_<6 digits>' after the city, got {name!r}")
    return CityscapesSplitLine(city, int(m["seq"]), int(m["frame"]))


def format_cityscapes_split_line(line: CityscapesSplitLine) -> str:
    return f"{line.city} {line.name}"


def read_cityscapes_split(path: str | os.PathLike[str]) -> list[CityscapesSplitLine]:
    """Read a ManyDepth Cityscapes split file (``test_files.txt``)."""
    path = Path(path)
    lines = [parse_cityscapes_split_line(text, f"{path}:{lineno}") for lineno, text in _read_lines(path)]
    if not lines:
        raise SplitError(f"{path}: split file holds no lines")
    return lines


def write_cityscapes_split(path: str | os.PathLike[str], lines: Sequence[CityscapesSplitLine]) -> None:
    write_text(path, "".join(format_cityscapes_split_line(line) + "\n" for line in lines))
