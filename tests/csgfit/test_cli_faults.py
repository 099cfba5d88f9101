"""Bad inputs and faults through the `csgfit` CLI: one line, documented exit code, no traceback, no partial or
destroyed outputs; SIGINT leaves no partial outputs; byte-identical tree.json across runs and --threads 1/2."""
from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from csgfit.cli import main
from csgfit.csg import loads_tree_json
from csgfit.exceptions import CsgfitError
from csgfit.io import write_cloud
from csgfit.scenes import make_scene, scan_scene

CSGFIT = [sys.executable, "-m", "csgfit.cli"]


def _ascii_ply(rows, declared=None):
    head = f"ply\nformat ascii 1.0\nelement vertex {len(rows) if declared is None else declared}\n" \
           "property float x\nproperty float y\nproperty float z\nend_header\n"
    return (head + "".join(" ".join(str(v) for v in r) + "\n" for r in rows)).encode()


def _binary_ply(n, keep_bytes=None):
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n" \
           "property float z\nend_header\n".encode()
    body = np.random.default_rng(0).normal(size=(n, 3)).astype("<f4").tobytes()
    return head + (body if keep_bytes is None else body[:keep_bytes])


RNG = np.random.default_rng(0)
CUBE = RNG.uniform(-1, 1, size=(200, 3))
BAD_FILES = {  # name -> (bytes, exit code, fragment of the message)
    "empty.ply": (b"", 8, "empty"),
    "header_only.ply": (_ascii_ply([]), 8, "element vertex 0"),
    "truncated.ply": (_binary_ply(100, keep_bytes=700), 2, "truncated"),
    "wrong_count.ply": (_ascii_ply(CUBE[:20].tolist(), declared=40), 2, "40"),
    "text_in_float.ply": (_ascii_ply([[0, 0, 0], [1, "abc", 2]] + CUBE[:20].tolist()), 2, "abc"),
    "png.ply": (b"\x89PNG\r\n\x1a\n" + b"\0" * 64, 2, "PNG"),
    "nan.xyz": (("\n".join(" ".join(map(str, r)) for r in CUBE.tolist()) + "\nnan 0 0\ninf 1 1\n").encode(), 3, "NaN"),
    "five.xyz": (("\n".join(" ".join(map(str, r)) for r in CUBE[:5].tolist()) + "\n").encode(), 3, "5"),
    "nine.xyz": (("\n".join(" ".join(map(str, r)) for r in CUBE[:9].tolist()) + "\n").encode(), 3, "9"),
    "identical.xyz": (("1 2 3\n" * 50).encode(), 3, "identical"),
    "line.xyz": (("\n".join(f"{t} {2 * t} {3 * t}" for t in np.linspace(0, 1, 50)) + "\n").encode(), 3, "line"),
    "plane.xyz": (("\n".join(f"{x} {y} 0" for x, y in RNG.uniform(size=(60, 2))) + "\n").encode(), 3, "plane"),
    "huge.xyz": (("\n".join(" ".join(str(v * 1e12) for v in r) for r in CUBE.tolist()) + "\n").encode(), 3,
                 "magnitude"),
    "unknown.abc": (b"1 2 3\n", 2, ".abc"),
}


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_input_files(tmp_path, capsys, name):
    data, code, frag = BAD_FILES[name]
    src = tmp_path / name
    src.write_bytes(data)
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "tree.json"
    keep.write_text("precious")           # an existing output must survive a failed run
    rc = main([str(src), "-o", str(keep), "--mesh", str(out / "m.stl"), "-q"])
    line = _one_error_line(capsys.readouterr().err)
    assert rc == code, (name, rc, line)
    assert frag.lower() in line.lower(), (name, line)
    assert keep.read_text() == "precious" and sorted(p.name for p in out.iterdir()) == ["tree.json"]


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("scan") / "dir with spaces ü"
    d.mkdir()
    pts, nrm = scan_scene(make_scene("box", 0), n_points=4000, seed=0)
    return write_cloud(d / "pärt 1.ply", pts, nrm)


def test_path_with_spaces_and_non_ascii_works(scan_file, tmp_path, capsys):
    out = tmp_path / "tréé out.json"
    assert main([str(scan_file), "-o", str(out), "-q", "--pipeline", "fast"]) == 0
    assert loads_tree_json(out.read_text()).tree.n_primitives >= 1
    capsys.readouterr()


def test_output_faults(scan_file, tmp_path, capsys):
    assert main([str(scan_file), "-o", str(tmp_path), "-q"]) == 5                   # output is a directory
    assert "directory" in _one_error_line(capsys.readouterr().err)
    assert main([str(scan_file), "-o", str(tmp_path / "no" / "t.json"), "-q"]) == 5
    _one_error_line(capsys.readouterr().err)
    assert main([str(scan_file), "-o", str(tmp_path / "t.json"), "--pipeline", "nope", "-q"]) == 6
    assert "nope" in _one_error_line(capsys.readouterr().err)
    assert main([str(scan_file), "-o", str(tmp_path / "t.json"), "--mesh", str(tmp_path / "m.xyz"), "-q"]) == 5
    _one_error_line(capsys.readouterr().err)
    assert sorted(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text,frag", [
    ("", "json"), ("{", "json"), ("[]", "object"), ('{"format": "csgfit.tree", "version": 99}', "version"),
    ('{"format": "other", "version": 1}', "format"),
])
def test_malformed_tree_json_for_mesh(tmp_path, capsys, text, frag):
    src = tmp_path / "tree.json"
    src.write_text(text)
    assert main(["mesh", str(src), "-o", str(tmp_path / "m.stl")]) == 7
    assert frag in _one_error_line(capsys.readouterr().err).lower()
    assert not (tmp_path / "m.stl").exists()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.recursive(st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=8),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                    max_leaves=20))
def test_tree_json_fuzz_raises_only_tree_format_errors(doc):
    for candidate in (doc, {"format": "csgfit.tree", "version": 1, "tree": doc}):
        try:
            loads_tree_json(json.dumps(candidate))
        except CsgfitError:
            pass


def test_big_cloud_is_downsampled_not_crashing(tmp_path, capsys):
    pts, nrm = scan_scene(make_scene("box", 1), n_points=20000, seed=1)
    big = np.repeat(pts, 100, axis=0) + np.random.default_rng(0).normal(scale=1e-4, size=(2_000_000, 3))
    src = write_cloud(tmp_path / "big.ply", big, np.repeat(nrm, 100, axis=0))
    assert main([str(src), "-o", str(tmp_path / "t.json"), "-q", "--pipeline", "fast"]) == 0
    doc = loads_tree_json((tmp_path / "t.json").read_text())
    assert doc.input.n_points == 2_000_000 and doc.tree.n_primitives >= 1
    capsys.readouterr()


def test_byte_identical_across_runs_and_threads(scan_file, tmp_path):
    outs = []
    for i, threads in enumerate(("1", "2", "2")):
        out = tmp_path / f"t{i}.json"
        r = subprocess.run(CSGFIT + [str(scan_file), "-o", str(out), "-q", "--threads", threads], capture_output=True)
        assert r.returncode == 0, r.stderr.decode()[-500:]
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] == outs[2]


def _interrupt_fit(tmp_path, wait_for: str | None, after: float = 0.0):
    """Start `csgfit` on a flange scan, send SIGINT once stderr shows `wait_for` (None: as soon as the
    process has mapped open3d's native library, i.e. while `import open3d` runs, plus `after` s) and return
    (returncode, stderr, files left in the output folder)."""
    import threading

    src = tmp_path / "scan.ply"
    if not src.is_file():
        pts, nrm = scan_scene(make_scene("flange", 0), n_points=20000, seed=0)
        write_cloud(src, pts, nrm)
    out = tmp_path / f"out{after}"
    out.mkdir()
    proc = subprocess.Popen(CSGFIT + [str(src), "-o", str(out / "t.json"), "--mesh", str(out / "m.stl"),
                                      "--png", str(out / "p.png"), "--threads", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    seen = threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if wait_for is not None and wait_for in line:
                seen.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    if wait_for is None:
        maps, t0 = Path(f"/proc/{proc.pid}/maps"), time.time()
        while proc.poll() is None and time.time() - t0 < 240 and "open3d" not in maps.read_text():
            time.sleep(0.005)
        time.sleep(after)
    else:
        assert seen.wait(timeout=240) or proc.poll() is not None, "".join(lines)[-800:]
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=120)
    reader.join(timeout=10)
    return proc.returncode, "".join(lines), sorted(p.name for p in out.iterdir())


def test_sigint_inside_the_pipeline_leaves_no_partial_outputs(tmp_path):
    # signal only once a stage has finished, so this is inside the pipeline on any machine speed
    code, err, left = _interrupt_fit(tmp_path, wait_for="\u2713")
    if code == 0:
        pytest.skip("the run finished before the signal arrived")
    assert code == 130, err[-800:]
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "error: interrupted"
    assert left == []


def test_sigint_during_imports_is_an_interruption_not_a_crash(tmp_path):
    # CI once caught the signal while open3d's native module was initialising: pybind turned the
    # KeyboardInterrupt into "ImportError: initialization failed", a traceback and exit 1 (and the
    # half-initialised module's finalisers turned even a clean exit(130) into 1). Here that window was
    # 20-200 ms after the library is mapped; the delays cover it and the moments around it.
    if not Path("/proc/self/maps").is_file():
        pytest.skip("needs /proc to see when open3d is being imported")
    for after in (0.0, 0.05, 0.1, 0.2, 0.4):
        code, err, left = _interrupt_fit(tmp_path, wait_for=None, after=after)
        assert code == 130, (after, err[-800:])
        assert "Traceback" not in err and "\u256d" not in err, (after, err[-800:])  # no rich traceback box
        assert err.strip().splitlines()[-1] == "error: interrupted", (after, err[-800:])
        assert left == []
