"""Atomic file writes: a reader never sees a half-written checkpoint, metrics file or report.

Every write goes to a temporary file in the destination folder, is flushed and fsync'ed, then
renamed over the target (``os.replace`` is atomic on POSIX within one file system).

The temporary is ``.<name>.<pid>.<random>.tmp``. A writer killed mid-write (SIGKILL: no cleanup
runs) leaves it behind, where a DVC output folder would keep it; a producer that owns its folder
removes such leftovers with :func:`remove_stale_temporaries` (the writing process is gone).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()

__all__ = [
    "atomic_open",
    "write_text",
    "write_bytes",
    "write_json",
    "save_npz",
    "torch_save",
    "remove_stale_temporaries",
]

#: ``.<name>.<pid>.<random>.tmp`` (this module's temporaries) or ``.<name>.<random>.tmp`` (those of
#: earlier versions, which named no process).
_TEMPORARY = re.compile(r"^\..+?(?:\.(?P<pid>\d+))?\.[A-Za-z0-9_]{8}\.tmp$")


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary sibling of ``path`` for writing; rename it over ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp creates 0600; artifacts must be as readable as any file
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike[str], text: str) -> None:
    with atomic_open(path, "w") as fh:
        fh.write(text)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def write_json(path: str | os.PathLike[str], obj: Any, *, indent: int = 2) -> None:
    write_text(path, json.dumps(obj, indent=indent, sort_keys=True) + "\n")


def save_npz(path: str | os.PathLike[str], *, compressed: bool = True, **arrays: Any) -> None:
    import numpy as np

    with atomic_open(path, "wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **arrays)


def torch_save(path: str | os.PathLike[str], obj: Any) -> None:
    import torch

    with atomic_open(path, "wb") as fh:
        torch.save(obj, fh)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # another user's process (or not ours to judge): keep its file
    return True


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporaries :func:`atomic_open` left in ``folder`` (not below it) when its writer died.

    A temporary whose writing process is still running (this one included) is kept, as is any file
    not named like one of ours. Returns the removed paths, sorted.
    """
    d = Path(folder)
    if not d.is_dir():
        return []
    removed = []
    for p in sorted(d.iterdir()):
        m = _TEMPORARY.match(p.name)
        if m is None or not p.is_file():
            continue
        if m["pid"] is not None and _alive(int(m["pid"])):
            continue
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            removed.append(p)
    return removed
