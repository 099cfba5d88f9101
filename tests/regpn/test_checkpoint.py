"""regpn.checkpoint: plain data in safetensors files, read without pickle or torch, one clean error for every
unusable file."""
from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys

import numpy as np
import pytest
import torch

from crafted import write_crafted_checkpoint as _crafted
from regpn.checkpoint import WEIGHTS_DIR, load_checkpoint, read_checkpoint, save_checkpoint, shipped_weights
from regpn.cli import main
from regpn.errors import CheckpointError
from regpn.models import build_model, model_from_checkpoint
from regpn.predict import Regressor

TINY = {"width": 0.25, "npoint1": 32, "npoint2": 8, "nsample": 8}
SHIPPED = ["default", "industrial", "parts"]


def _tiny_checkpoint(path):
    model = build_model("regpn_plus", preset="paper", **TINY)
    save_checkpoint({"model": "regpn_plus", "config": model.config, "preset": "paper",
                     "state_dict": model.state_dict()}, path)
    return path


def test_the_crafted_file_is_real(tmp_path):
    # the unsafe loader runs the payload: the file appears (this is what regpn must never do)
    target = tmp_path / "created_by_pickle"
    with open(_crafted(tmp_path / "evil.safetensors", target), "rb") as f:  # a file object: read as a pickle
        torch.load(f, weights_only=False)
    assert target.exists()


@pytest.mark.parametrize("raw_pickle", [False, True])
def test_a_pickle_is_refused_without_running(tmp_path, raw_pickle):
    target = tmp_path / "created_by_pickle"
    path = _crafted(tmp_path / "evil.safetensors", target, raw_pickle=raw_pickle)
    for load in (read_checkpoint, load_checkpoint, Regressor.from_checkpoint):
        with pytest.raises(CheckpointError) as err:
            load(path)
        msg = str(err.value)
        assert "\n" not in msg and str(path) in msg and "not a readable safetensors file" in msg
        assert not target.exists()
    assert isinstance(err.value, ValueError) and err.value.path == path


@pytest.mark.parametrize("content", [b"", b"definitely not a checkpoint " * 8, struct.pack("<Q", 10 ** 12) + b"{}"])
def test_corrupt_files(tmp_path, content):
    path = tmp_path / "bad.safetensors"
    path.write_bytes(content)
    for load in (read_checkpoint, Regressor.from_checkpoint):
        with pytest.raises(CheckpointError, match="not a readable safetensors file") as err:
            load(path)
        assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_truncated_checkpoint(tmp_path):
    good = _tiny_checkpoint(tmp_path / "good.safetensors").read_bytes()
    path = tmp_path / "cut.safetensors"
    path.write_bytes(good[:len(good) // 2])
    with pytest.raises(CheckpointError, match="cut.safetensors") as err:
        read_checkpoint(path)
    assert "\n" not in str(err.value)


def test_foreign_and_mismatched_files(tmp_path):
    from safetensors.numpy import save_file

    save_file({"w": np.zeros(3, np.float32)}, tmp_path / "foreign.safetensors")
    with pytest.raises(CheckpointError, match="without regpn's header"):
        read_checkpoint(tmp_path / "foreign.safetensors")
    save_file({"w": np.zeros(3, np.float32)}, tmp_path / "damaged.safetensors",
              metadata={"format": "regpn-checkpoint/1", "regpn.tree": '{"model": {"__tensor__": "nope"}'})
    with pytest.raises(CheckpointError, match="damaged header"):
        read_checkpoint(tmp_path / "damaged.safetensors")
    save_checkpoint({"weights": torch.zeros(3)}, tmp_path / "dict.safetensors")
    with pytest.raises(CheckpointError, match="no model, config, state_dict"):
        load_checkpoint(tmp_path / "dict.safetensors")
    save_checkpoint({"model": "regpn_plus", "config": {}, "state_dict": {"a": 1}}, tmp_path / "sd.safetensors")
    with pytest.raises(CheckpointError, match="state_dict is not a dict of tensors"):
        load_checkpoint(tmp_path / "sd.safetensors")
    ck = load_checkpoint(_tiny_checkpoint(tmp_path / "tiny.safetensors"))
    for bad in ({**ck, "model": "no_such_model"}, {**ck, "config": {**ck["config"], "width": 0.5}},
                {**ck, "config": {**ck["config"], "bogus": 1}}):
        with pytest.raises(CheckpointError, match="cannot be built") as err:
            model_from_checkpoint(bad, "x.safetensors")
        assert "\n" not in str(err.value) and len(str(err.value)) < 400
    with pytest.raises(FileNotFoundError):
        read_checkpoint(tmp_path / "missing.safetensors")
    with pytest.raises(FileNotFoundError, match="shipped weights missing"):
        shipped_weights("no_such_weights")


def test_save_refuses_objects_and_writes_nothing(tmp_path):
    path = tmp_path / "ck.safetensors"
    for bad, where in (({"a": np.float64(1.0)}, "checkpoint/a"), ({"a": [1, {"b": object()}]}, "checkpoint/a/1/b"),
                       ({(1, 2): 3}, "key (1, 2)")):
        with pytest.raises(TypeError, match=re.escape(where)):
            save_checkpoint(bad, path)
        assert list(tmp_path.iterdir()) == []


def test_plain_data_round_trips_exactly(tmp_path):
    """Types, key types, order and bytes come back as written: int keys (optimiser state), tuples, NaN, big
    ints (numpy's generator state), 0-d tensors, float16, keys that look like the file's own markers."""
    path = tmp_path / "ck.safetensors"
    plain = {"t": torch.arange(3), "half": torch.randn(2, 3).half(), "step": torch.tensor(7.0),
             "n": [1, 2.5, None, True, "s", (1, (2, 3)), float("nan"), 2 ** 100],
             "d": {0: {"x": torch.ones(2)}, 5: []}, "__tuple__": {"__tensor__": "not a tensor"}, "empty": {},
             "np": np.arange(4, dtype=np.int32)}
    save_checkpoint(plain, path)
    back = load_checkpoint(path, require=())
    assert list(back) == list(plain) and list(back["d"]) == [0, 5]
    for k in ("t", "half", "step"):
        assert back[k].dtype == plain[k].dtype and back[k].shape == plain[k].shape and torch.equal(back[k], plain[k])
    assert back["n"][:6] == plain["n"][:6] and back["n"][6] != back["n"][6] and back["n"][7] == 2 ** 100
    assert isinstance(back["n"][5], tuple) and isinstance(back["n"][5][1], tuple)
    assert torch.equal(back["d"][0]["x"], torch.ones(2)) and back["d"][5] == []
    assert back["__tuple__"] == {"__tensor__": "not a tensor"} and back["empty"] == {}
    assert np.array_equal(read_checkpoint(path, require=())["np"], plain["np"])


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_weights_are_plain_data_with_their_metadata(name):
    path = shipped_weights(name)
    ck = read_checkpoint(path)
    meta = json.loads((WEIGHTS_DIR / f"{name}.json").read_text())
    assert ck["meta"] == meta  # one record, in both places
    from regpn.recipes import get_recipe

    assert meta["version"] == get_recipe(name)["version"] and meta["recipe"] == name
    assert all(v.dtype == np.float16 for v in ck["state_dict"].values() if v.dtype.kind == "f")
    assert Regressor.from_checkpoint(path).meta == meta
    shipped = sorted(p.name for p in WEIGHTS_DIR.iterdir())
    assert shipped == sorted(f"{n}{s}" for n in SHIPPED for s in (".json", ".safetensors"))  # no pickles


def test_reading_needs_no_torch():
    code = ("import sys; from regpn.checkpoint import read_checkpoint, shipped_weights; "
            "ck = read_checkpoint(shipped_weights('default')); print(len(ck['state_dict']), 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    n, torch_imported = out.stdout.split()
    assert int(n) > 10 and torch_imported == "False"


def _run_main(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as ex:
        main(argv)
    return ex.value.code, capsys.readouterr().err


def test_cli_evaluate_refuses_a_crafted_checkpoint(tmp_path, capsys):
    target = tmp_path / "created_by_pickle"
    evil = _crafted(tmp_path / "evil.safetensors", target)
    code, err = _run_main(["evaluate", "--checkpoint", str(evil), "--data", str(tmp_path)], capsys)
    assert code == 2 and not target.exists()
    assert err.count("\n") == 1 and err.startswith("error: checkpoint ") and str(evil) in err
    assert "Traceback" not in err


def test_cli_predict_refuses_a_crafted_checkpoint(tmp_path):
    target = tmp_path / "created_by_pickle"
    evil = _crafted(tmp_path / "evil.safetensors", target)
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, np.random.default_rng(0).normal(size=(600, 3)))
    env = {**os.environ, "COLUMNS": "60"}  # a narrow terminal must not wrap the line
    r = subprocess.run([sys.executable, "-m", "regpn", "predict", str(cloud), "--checkpoint", str(evil)],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2 and r.stdout == "" and not target.exists()
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: checkpoint ") and "safetensors" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
