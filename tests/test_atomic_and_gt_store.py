"""Atomic writes never leave a partial file; the sparse GT artifact round-trips exactly."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from umdepth.atomic import atomic_open, write_json
from umdepth.data.depth_gt import DepthGTError, load_depth_gt, save_depth_gt


def test_atomic_failure_keeps_previous_content(tmp_path):
    target = tmp_path / "metrics.json"
    write_json(target, {"abs_rel": 0.1})
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as fh:
            fh.write('{"abs_rel": ')
            raise RuntimeError("killed mid-write")
    assert json.loads(target.read_text()) == {"abs_rel": 0.1}
    assert sorted(os.listdir(tmp_path)) == ["metrics.json"]  # no temp file left behind


def test_atomic_rejects_append_mode(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        with atomic_open(tmp_path / "x", "a"):
            pass


def test_depth_gt_round_trip_ragged(tmp_path):
    rng = np.random.default_rng(0)
    maps = []
    for h, w in ((5, 7), (4, 9), (6, 6)):
        m = rng.uniform(1, 80, size=(h, w)).astype(np.float32)
        m[rng.random((h, w)) < 0.7] = 0.0
        maps.append(m)
    names = ["d/a 1 l", "d/a 2 l", "d/b 3 r"]
    path = tmp_path / "gt.npz"
    save_depth_gt(path, maps, names)
    gt = load_depth_gt(path)
    assert len(gt) == 3 and gt.names == tuple(names)
    for a, b in zip(maps, gt):
        np.testing.assert_array_equal(a, b)
    idx, depth, shape = gt.sparse(1)
    assert shape == (4, 9) and idx.size == np.count_nonzero(maps[1])


def test_depth_gt_errors(tmp_path):
    with pytest.raises(DepthGTError, match="not found"):
        load_depth_gt(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DepthGTError, match="bad.npz: cannot read"):
        load_depth_gt(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(DepthGTError, match="missing arrays"):
        load_depth_gt(other)
    with pytest.raises(DepthGTError, match="must be 2-D"):
        save_depth_gt(tmp_path / "g.npz", [np.zeros(3)], ["a"])
    with pytest.raises(DepthGTError, match="2 names"):
        save_depth_gt(tmp_path / "g.npz", [np.zeros((2, 2))], ["a", "b"])


def test_atomic_files_get_umask_permissions(tmp_path):
    import stat

    mask = os.umask(0)
    os.umask(mask)
    write_json(tmp_path / "m.json", {})
    assert stat.S_IMODE((tmp_path / "m.json").stat().st_mode) == 0o666 & ~mask


def _killed_writer(target) -> None:
    """A process killed (SIGKILL) inside an atomic write: it leaves its temporary behind."""
    import subprocess
    import sys

    code = (
        "import os, signal, sys\nfrom umdepth.atomic import atomic_open\n"
        "with atomic_open(sys.argv[1], 'wb') as fh:\n    fh.write(b'half')\n    fh.flush()\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    assert subprocess.run([sys.executable, "-c", code, str(target)], check=False).returncode == -9


def test_temporaries_of_a_killed_writer_are_found_and_a_live_ones_kept(tmp_path):
    from umdepth.atomic import remove_stale_temporaries

    _killed_writer(tmp_path / "tables.md")
    left = [p for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].name.startswith(".tables.md.") and left[0].name.endswith(".tmp")
    with atomic_open(tmp_path / "live.txt", "w") as fh:  # this process's own write in flight is kept
        fh.write("x")
        assert remove_stale_temporaries(tmp_path) == left
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".live.txt.")]
    (tmp_path / ".tables.md.k3x9q2zz.tmp").write_bytes(b"")  # an older writer's name (no process id)
    (tmp_path / "notes.tmp").write_bytes(b"")  # not ours: never touched
    assert [p.name for p in remove_stale_temporaries(tmp_path)] == [".tables.md.k3x9q2zz.tmp"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.txt", "notes.tmp"]
