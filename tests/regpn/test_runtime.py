"""regpn.runtime: the numpy inference csgfit runs gives the torch predictor's outputs, reads the same files as
safely, and a fit never imports torch."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from crafted import write_crafted_checkpoint
from regpn import runtime
from regpn.checkpoint import load_checkpoint, save_checkpoint
from regpn.errors import CheckpointError
from regpn.models import build_model
from regpn.ops import ball_query, farthest_point_sample
from regpn.predict import WEIGHTS_DIR, Regressor
from regpn.synth import SynthConfig, generate_split

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ["default", "parts", "industrial"]


@pytest.fixture(scope="module")
def clouds():
    """24 clouds of each shipped preset (the weights' own preset), float32."""
    out = {}
    for name in SHIPPED:
        preset = load_checkpoint(WEIGHTS_DIR / f"{name}.pt")["preset"]
        out[name] = generate_split(SynthConfig(preset=preset), 24, 11, "test", workers=1)["points"].astype(np.float32)
    return out


def test_read_weights_is_the_torch_checkpoint():
    path = WEIGHTS_DIR / "default.pt"
    ours, theirs = runtime.read_weights(path), load_checkpoint(path)
    assert ours["model"] == theirs["model"] and ours["config"] == theirs["config"]
    assert ours["meta"] == theirs["meta"]
    assert ours["state_dict"].keys() == theirs["state_dict"].keys()
    for k, v in theirs["state_dict"].items():
        a = ours["state_dict"][k]
        assert a.shape == tuple(v.shape) and a.dtype == v.numpy().dtype, k
        np.testing.assert_array_equal(a, v.numpy(), err_msg=k)


def test_read_weights_refuses_without_running_code(tmp_path):
    target = tmp_path / "created_by_pickle"
    path = write_crafted_checkpoint(tmp_path / "evil.pt", target)
    with pytest.raises(CheckpointError) as err:
        runtime.read_weights(path)
    msg = str(err.value)
    assert "\n" not in msg and "refused" in msg and "io.open" in msg and str(path) in msg
    assert not target.exists()
    with pytest.raises(CheckpointError):  # load() hands it to torch's weights-only reader, which refuses too
        runtime.load(path)
    assert not target.exists()


@pytest.mark.parametrize("content", [b"", b"not a checkpoint " * 9, b"PK\x03\x04 cut"])
def test_read_weights_bad_files(tmp_path, content):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as err:
        runtime.read_weights(path)
    assert "\n" not in str(err.value) and "bad.pt" in str(err.value)
    with pytest.raises(FileNotFoundError):
        runtime.read_weights(tmp_path / "missing.pt")


def test_truncated_weights(tmp_path):
    good = (WEIGHTS_DIR / "default.pt").read_bytes()
    path = tmp_path / "cut.pt"
    path.write_bytes(good[:len(good) // 2])
    with pytest.raises(CheckpointError, match="cut.pt"):
        runtime.read_weights(path)


@pytest.mark.parametrize("start", [None, 5])
def test_farthest_point_sample_equals_the_torch_op(start):
    xyz = np.random.default_rng(0).normal(size=(4, 300, 3)).astype(np.float32)
    ours = runtime.farthest_point_sample(xyz, 40, start)
    theirs = farthest_point_sample(torch.from_numpy(xyz), 40, start).numpy()
    np.testing.assert_array_equal(ours, theirs)
    with pytest.raises(ValueError):
        runtime.farthest_point_sample(xyz, 301)


@pytest.mark.parametrize("radius, nsample, n", [(0.5, 16, 300), (0.05, 8, 300), (2.0, 40, 30)])
def test_ball_query_equals_the_torch_op(radius, nsample, n):
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(3, n, 3)).astype(np.float32)
    centres = np.concatenate([xyz[:, :10], rng.normal(size=(3, 6, 3)).astype(np.float32) * 3], axis=1)  # some empty
    ours = runtime.ball_query(radius, nsample, xyz, centres)
    theirs = ball_query(radius, nsample, torch.from_numpy(xyz), torch.from_numpy(centres)).numpy()
    np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("name", SHIPPED)
def test_forward_equals_the_torch_model(name, clouds):
    ours, theirs = runtime.load(name), Regressor.from_checkpoint(WEIGHTS_DIR / f"{name}.pt")
    assert isinstance(ours, runtime.NumpyRegressor) and ours.meta == theirs.meta
    x = clouds[name]
    out = ours.net.forward(x)
    with torch.inference_mode():
        ref = theirs.model(torch.from_numpy(x))
    for k, v in out.items():
        # measured max |diff| 6e-6 .. 1.6e-5 on the shipped weights (float32 sums in another order)
        np.testing.assert_allclose(v, ref[k].numpy(), atol=2e-4, rtol=0, err_msg=k)
    a, b = ours.predict(x), theirs.predict(x)
    np.testing.assert_array_equal(a[:, [0, 4]], b[:, [0, 4]])
    np.testing.assert_allclose(a, b, rtol=1e-3)
    pa, ma, qa = ours.predict_symmetry(x, k=3)
    pb, mb, qb = theirs.predict_symmetry(x, k=3)
    np.testing.assert_array_equal(ma, mb)
    np.testing.assert_allclose(qa, qb, atol=1e-4)


def test_refined_prediction_equals_the_torch_predictor(clouds):
    ours, theirs = runtime.load("default"), Regressor.from_checkpoint(WEIGHTS_DIR / "default.pt")
    x = clouds["default"]
    a, ra = ours.predict(x, refine=True, return_residual=True)
    b, rb = theirs.predict(x, refine=True, return_residual=True)
    np.testing.assert_array_equal(a[:, [0, 4]], b[:, [0, 4]])
    # the same refinement from starts 1e-5 apart: the same fits (an exponent along a flat valley may drift)
    rel = np.abs(ra - rb) / rb
    assert np.median(rel) < 1e-6 and (rel < 1e-3).mean() >= 0.95


def test_predict_shapes_and_resampling(clouds):
    reg = runtime.load("default")
    one = clouds["default"][0]
    p = reg.predict(one)
    assert p.shape == (10,) and p[0] == int(p[0])
    few = reg.predict(one[:100][None], seed=3)  # resampled up to 512 points
    assert few.shape == (1, 10)
    np.testing.assert_array_equal(few, reg.predict(one[:100][None], seed=3))
    with pytest.raises(ValueError, match="shape"):
        reg.predict(np.zeros((2, 5)))


def test_other_models_load_through_torch(tmp_path):
    model = build_model("regpn", preset="paper", width=0.25, npoint1=32, npoint2=8, nsample=8)
    path = tmp_path / "plain.pt"
    save_checkpoint({"model": "regpn", "config": model.config, "preset": "paper", "state_dict": model.state_dict()},
                    path)
    assert isinstance(runtime.load(path), Regressor)
    with pytest.raises(FileNotFoundError):
        runtime.load("no_such_weights")


def test_a_fit_never_imports_torch():
    code = ("import sys, csgfit; r = csgfit.fit_primitives('examples/hex_nut.ply', seed=0, threads=1); "
            "assert r.tree is not None; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_a_tensor_outside_its_storage_is_refused(tmp_path):
    import zipfile

    src = WEIGHTS_DIR / "default.pt"
    path = tmp_path / "stretched.pt"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(path, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename.endswith("data/0"):
                data = data[:8]  # the first tensor's storage cut to 4 float16 values: its size no longer fits
            zout.writestr(item, data)
    with pytest.raises(CheckpointError, match="outside its storage"):
        runtime.read_weights(path)
