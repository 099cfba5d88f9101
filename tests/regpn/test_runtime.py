"""regpn.runtime: load() gives the numpy regressor for the shipped weights (a fit never imports torch) and the
torch predictor for the models the numpy one does not cover."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from regpn import runtime
from regpn.checkpoint import save_checkpoint, shipped_weights
from regpn.errors import CheckpointError
from regpn.models import build_model
from regpn.numpy_model import NumpyRegressor
from regpn.predict import Regressor

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["default", "parts", "industrial"])
def test_shipped_names_and_paths_load_the_numpy_regressor(name):
    by_name, by_path = runtime.load(name), runtime.load(shipped_weights(name))
    assert isinstance(by_name, NumpyRegressor) and isinstance(by_path, NumpyRegressor)
    assert by_name.meta == by_path.meta and by_name.meta["recipe"] == name
    assert runtime.weights_path(name) == shipped_weights(name)


def test_other_models_load_through_torch(tmp_path):
    model = build_model("regpn", preset="paper", width=0.25, npoint1=32, npoint2=8, nsample=8)
    path = tmp_path / "plain.safetensors"
    save_checkpoint({"model": "regpn", "config": model.config, "preset": "paper", "state_dict": model.state_dict()},
                    path)
    assert isinstance(runtime.load(path), Regressor)
    with pytest.raises(FileNotFoundError):
        runtime.load("no_such_weights")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="bad.safetensors"):
        runtime.load(bad)


@pytest.mark.slow
def test_a_fit_never_imports_torch():
    code = ("import sys, csgfit; r = csgfit.fit_primitives('examples/hex_nut.ply', seed=0, threads=1); "
            "assert r.tree is not None; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False"
