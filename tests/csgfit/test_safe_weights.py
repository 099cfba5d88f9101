"""A pipeline whose ``fit.weights`` names a crafted checkpoint: csgfit refuses it (exit 6, one line) and the
code hidden in a pickle never runs (weights are safetensors files: a pickle is not read at all)."""
from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _crafted_module():
    """tests/regpn/crafted.py (the test folders are not packages)."""
    spec = importlib.util.spec_from_file_location("regpn_tests_crafted", REPO / "tests" / "regpn" / "crafted.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_crafted_weights_in_a_pipeline_are_refused(tmp_path):
    target = tmp_path / "created_by_pickle"
    evil = tmp_path / "evil.safetensors"
    _crafted_module().write_crafted_checkpoint(evil, target)
    text = (REPO / "pipelines" / "configs" / "default.yaml").read_text()
    text, n = re.subn(r"(?m)^(\s*weights:\s*)\S+", lambda m: m.group(1) + str(evil), text)
    assert n == 1
    pipeline = tmp_path / "evil.yaml"
    pipeline.write_text(text)
    csgfit = Path(sys.executable).with_name("csgfit")
    tree = tmp_path / "tree.json"
    r = subprocess.run([str(csgfit), str(REPO / "examples" / "flange.ply"), "-o", str(tree), "--pipeline",
                        str(pipeline)], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "COLUMNS": "60"})
    assert r.returncode == 6, r.stderr
    lines = r.stderr.strip().splitlines()  # the stages' progress lines, then the error
    errors = [ln for ln in lines if "error" in ln.lower()]
    assert len(errors) == 1 and lines[-1] == errors[0] and errors[0].startswith("error:"), r.stderr
    assert "evil.safetensors" in errors[0] and "not a readable safetensors file" in errors[0]
    assert "Traceback" not in r.stderr
    assert not tree.exists() and not target.exists()
