"""Bad inputs and faults through the `csgfit` CLI: one line, documented exit code, no traceback, no partial or
destroyed outputs; SIGINT leaves no partial outputs; byte-identical tree.json across runs and --threads 1/2."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from csgfit.cli import main
from csgfit.csg import loads_tree_json
from csgfit.exceptions import CsgfitError
from csgfit.exchange.io import write_cloud
from csgfit.synthetic.scenes import make_scene, scan_scene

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


@pytest.mark.slow
def test_byte_identical_across_runs_and_threads(scan_file, tmp_path):
    outs = []
    for i, threads in enumerate(("1", "2", "2")):
        out = tmp_path / f"t{i}.json"
        # --time-budget 0: a subprocess reads the real clock, and a budget that runs out on a loaded machine
        # would make the runs differ by its speed
        r = subprocess.run(CSGFIT + [str(scan_file), "-o", str(out), "-q", "--threads", threads, "--time-budget", "0"],
                           capture_output=True)
        assert r.returncode == 0, r.stderr.decode()[-500:]
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] == outs[2]


# Ctrl-C at every kind of moment. The signal comes from inside the csgfit process itself (sigint_at.py
# sends it when a module starts importing, an extension module initialises, a stage or a writer is
# entered, an output is about to be moved...), so no case depends on timing. Before these cases, a SIGINT
# in manifold3d's native initialisation was lost (exit 0, every output written) or killed the process
# (SIGABRT / SIGSEGV), one in open3d's became "ImportError: initialization failed", one during start-up
# or while the interpreter finished printed a traceback, and one between two moves left tree.json alone.
SIGINT_AT = Path(__file__).with_name("sigint_at.py")
REPO = Path(__file__).resolve().parents[2]
OUTPUTS = ["m.stl", "p.png", "t.json"]
SIGINT_MOMENTS = {  # id -> (moment, exit code, files left in the output folder)
    "startup-before-main-takes-sigint": ("import:typer", 130, []),
    "main-entered": ("call:csgfit.cli:main", 130, []),
    "scipy-import-starts": ("import:scipy.optimize", 130, []),
    "scipy-native-init": ("native:scipy.spatial._ckdtree", 130, []),
    "open3d-native-init": ("native:open3d.pybind", 130, []),
    "manifold3d-native-init": ("native:manifold3d", 130, []),
    "stage-preprocess": ("stage:preprocess", 130, []),
    "stage-segmentation": ("stage:segmentation", 130, []),
    "stage-fit": ("stage:fit", 130, []),
    "stage-assemble": ("stage:assemble", 130, []),
    "writing-outputs": ("call:csgfit.exchange.export:export_mesh", 130, []),      # tree.json's temporary file exists
    "outputs-written-none-moved": ("return:csgfit.report.render:render_fit", 130, []),
    # the moves are one step: once one output is moved, the others follow, then the Ctrl-C is answered
    # (before, a Ctrl-C between two moves left tree.json alone in place)
    "outputs-being-moved": ("rename:2", 130, OUTPUTS),
    # once every output is in place the CLI leaves with os._exit: no interpreter teardown (atexit handlers,
    # module finalizers) is left for a Ctrl-C to interrupt, so the moment is never reached
    "interpreter-finishing": ("atexit", 0, OUTPUTS),
    "no-signal": ("never", 0, OUTPUTS),
    # the shipped weights run on numpy (regpn.runtime): a fit never starts importing torch
    "torch-never-imported": ("import:torch", 0, OUTPUTS),
}
NEVER_REACHED = ("never", "atexit", "import:torch")


@pytest.fixture(scope="module")
def small_example():
    return min(sorted((REPO / "examples").glob("*.ply")), key=lambda p: p.stat().st_size)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(SIGINT_MOMENTS))
def test_sigint_at_any_moment(case, small_example, tmp_path):
    moment, code, files = SIGINT_MOMENTS[case]
    out, report = tmp_path / "out", tmp_path / "fired"
    out.mkdir()
    args = [str(small_example), "-o", str(out / "t.json"), "--mesh", str(out / "m.stl"), "--png", str(out / "p.png"),
            "--pipeline", "fast", "--threads", "1", "-q"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    r = subprocess.run([sys.executable, str(SIGINT_AT), moment, str(report), *args], capture_output=True,
                       text=True, env=env, timeout=300)
    fired = report.read_text() if report.exists() else ""
    assert fired == ("" if moment in NEVER_REACHED else moment), (case, r.returncode, r.stderr[-800:])
    assert r.returncode == code, (case, r.stderr[-800:])
    for bad in ("Traceback", "\u256d", "Exception ignored", "Aborted!"):  # \u256d: a rich traceback box
        assert bad not in r.stderr, (case, r.stderr[-800:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    if code == 130:
        assert lines[-1] == "error: interrupted" and sum(ln.startswith("error:") for ln in lines) == 1, lines
    else:
        assert not any(ln.startswith("error:") for ln in lines), lines
    assert sorted(p.name for p in out.iterdir()) == files  # no temporary files either
    if files:
        assert loads_tree_json((out / "t.json").read_text()).tree.n_primitives >= 1
