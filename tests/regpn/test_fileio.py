"""regpn.fileio.atomic_write: all or nothing, the destination's mode kept, no temporary file left."""
from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from regpn.fileio import atomic_path, atomic_write, write_json, write_text


def test_replaces_only_when_the_block_succeeds(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_write(path) as f:
            f.write(b"half-")
            raise RuntimeError("writer failed")
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["a.bin"]
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(tmp_path / "new.bin") as f:
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == ["a.bin"]
    with atomic_write(path) as f:
        f.write(b"new")
    assert path.read_bytes() == b"new" and os.listdir(tmp_path) == ["a.bin"]


def test_libraries_write_through_it_and_modes(tmp_path):
    data = {"x": np.arange(6.0).reshape(2, 3)}
    with atomic_write(tmp_path / "d.npz") as f:
        np.savez(f, **data)
    np.savez(tmp_path / "ref.npz", **data)
    assert (tmp_path / "d.npz").read_bytes() == (tmp_path / "ref.npz").read_bytes()
    with atomic_write(tmp_path / "t.png") as f:
        import matplotlib.figure

        matplotlib.figure.Figure(figsize=(1, 1)).savefig(f, format="png")
    assert (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    write_json(tmp_path / "m.json", {"a": [1, 2]})
    assert json.loads((tmp_path / "m.json").read_text()) == {"a": [1, 2]}
    assert (tmp_path / "m.json").read_text().endswith("]\n}\n")
    umask = os.umask(0o022); os.umask(umask)
    assert stat.S_IMODE((tmp_path / "m.json").stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600
    os.chmod(tmp_path / "m.json", 0o640)
    write_text(tmp_path / "m.json", "x")
    assert stat.S_IMODE((tmp_path / "m.json").stat().st_mode) == 0o640  # an existing file's mode is kept
    with pytest.raises(ValueError, match="write mode"):
        with atomic_write(tmp_path / "m.json", "a"):
            pass


def test_follows_a_symlink(tmp_path):
    (tmp_path / "real.txt").write_text("old")
    (tmp_path / "link.txt").symlink_to(tmp_path / "real.txt")
    write_text(tmp_path / "link.txt", "new")
    assert (tmp_path / "link.txt").is_symlink() and (tmp_path / "real.txt").read_text() == "new"


def test_atomic_path_for_writers_that_take_a_name(tmp_path):
    dest = tmp_path / "cloud.npy"
    with atomic_path(dest) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".tmp.npy") and tmp.exists()
        np.save(tmp, np.arange(3))  # keeps the name: it ends with .npy already
    assert np.array_equal(np.load(dest), np.arange(3)) and os.listdir(tmp_path) == ["cloud.npy"]
    with pytest.raises(OSError):
        with atomic_path(dest) as tmp:
            np.save(tmp, np.arange(5))
            raise OSError("disk full")
    assert np.array_equal(np.load(dest), np.arange(3)) and os.listdir(tmp_path) == ["cloud.npy"]
