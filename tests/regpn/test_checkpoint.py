"""regpn.checkpoint: plain-data checkpoints, weights-only loading, one clean error for every unusable file."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch

from crafted import write_crafted_checkpoint as _crafted
from regpn.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from regpn.cli import main
from regpn.errors import CheckpointError
from regpn.models import build_model
from regpn.predict import WEIGHTS_DIR, Regressor

TINY = {"width": 0.25, "npoint1": 32, "npoint2": 8, "nsample": 8}


def _tiny_checkpoint(path):
    model = build_model("regpn_plus", preset="paper", **TINY)
    save_checkpoint({"model": "regpn_plus", "config": model.config, "preset": "paper",
                     "state_dict": model.state_dict()}, path)
    return path


def test_the_crafted_file_is_real(tmp_path):
    # the unsafe loader runs the payload: the file appears (this is what regpn must never do)
    target = tmp_path / "created_by_pickle"
    torch.load(_crafted(tmp_path / "evil.pt", target), weights_only=False)
    assert target.exists()


@pytest.mark.parametrize("raw_pickle", [False, True])
def test_crafted_pickle_is_refused_without_running(tmp_path, raw_pickle):
    target = tmp_path / "created_by_pickle"
    path = _crafted(tmp_path / "evil.pt", target, raw_pickle=raw_pickle)  # raw: torch's legacy format
    for load in (load_checkpoint, Regressor.from_checkpoint):
        with pytest.raises(CheckpointError) as err:
            load(path)
        msg = str(err.value)
        assert "\n" not in msg and str(path) in msg and "io.open" in msg and "refused" in msg
        assert not target.exists()
    assert isinstance(err.value, ValueError) and err.value.path == path


@pytest.mark.parametrize("content, reason", [
    (b"", "empty or truncated"),
    (b"definitely not a checkpoint " * 8, "not a readable torch checkpoint"),
])
def test_corrupt_files(tmp_path, content, reason):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=reason) as err:
        Regressor.from_checkpoint(path)
    assert "\n" not in str(err.value)


def test_truncated_checkpoint(tmp_path):
    good = _tiny_checkpoint(tmp_path / "good.pt").read_bytes()
    path = tmp_path / "cut.pt"
    path.write_bytes(good[:len(good) // 2])
    with pytest.raises(CheckpointError, match="cut.pt") as err:
        load_checkpoint(path)
    assert "\n" not in str(err.value)


def test_foreign_and_mismatched_files(tmp_path):
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match=r"not a regpn checkpoint \(holds a list"):
        load_checkpoint(tmp_path / "list.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "dict.pt")
    with pytest.raises(CheckpointError, match="no model, config, state_dict"):
        load_checkpoint(tmp_path / "dict.pt")
    torch.save({"model": "regpn_plus", "config": {}, "state_dict": {"a": 1}}, tmp_path / "sd.pt")
    with pytest.raises(CheckpointError, match="state_dict is not a dict of tensors"):
        load_checkpoint(tmp_path / "sd.pt")
    ck = load_checkpoint(_tiny_checkpoint(tmp_path / "tiny.pt"))
    for bad in ({**ck, "model": "no_such_model"}, {**ck, "config": {**ck["config"], "width": 0.5}},
                {**ck, "config": {**ck["config"], "bogus": 1}}):
        with pytest.raises(CheckpointError, match="cannot be built") as err:
            model_from_checkpoint(bad, "x.pt")
        assert "\n" not in str(err.value) and len(str(err.value)) < 400
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_save_refuses_objects_and_writes_nothing(tmp_path):
    path = tmp_path / "ck.pt"
    for bad, where in (({"a": np.float64(1.0)}, "checkpoint['a']"), ({"a": [1, {"b": object()}]}, "['b']"),
                       ({(1, 2): 3}, "key (1, 2)")):
        with pytest.raises(TypeError, match=re.escape(where)):
            save_checkpoint(bad, path)
        assert list(tmp_path.iterdir()) == []
    plain = {"t": torch.arange(3), "n": [1, 2.5, None, True, "s", (1, 2)], "d": {0: {"x": torch.ones(2)}}}
    save_checkpoint(plain, path)
    back = torch.load(path, weights_only=True)
    assert torch.equal(back["t"], plain["t"]) and back["n"] == plain["n"] and torch.equal(back["d"][0]["x"],
                                                                                          torch.ones(2))


@pytest.mark.parametrize("name", ["default", "industrial"])
def test_shipped_weights_are_plain_data_with_their_metadata(name):
    ck = torch.load(WEIGHTS_DIR / f"{name}.pt", map_location="cpu", weights_only=True)
    meta = json.loads((WEIGHTS_DIR / f"{name}.json").read_text())
    assert ck["meta"] == meta  # one record, in both places
    from regpn.recipes import get_recipe

    assert meta["version"] == get_recipe(name)["version"] and meta["recipe"] == name
    assert (meta["date"], meta["commit"]) == {"default": ("2026-12-17", "afb33ce"),
                                              "industrial": ("2026-12-15", "8331d2b")}[name]
    assert all(v.dtype == torch.float16 for v in ck["state_dict"].values() if v.is_floating_point())
    assert Regressor.from_checkpoint(WEIGHTS_DIR / f"{name}.pt").meta == meta


def _run_main(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as ex:
        main(argv)
    return ex.value.code, capsys.readouterr().err


def test_cli_evaluate_refuses_a_crafted_checkpoint(tmp_path, capsys):
    target = tmp_path / "created_by_pickle"
    evil = _crafted(tmp_path / "evil.pt", target)
    code, err = _run_main(["evaluate", "--checkpoint", str(evil), "--data", str(tmp_path)], capsys)
    assert code == 2 and not target.exists()
    assert err.count("\n") == 1 and err.startswith("error: checkpoint ") and str(evil) in err
    assert "Traceback" not in err


def test_cli_predict_refuses_a_crafted_checkpoint(tmp_path):
    target = tmp_path / "created_by_pickle"
    evil = _crafted(tmp_path / "evil.pt", target)
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, np.random.default_rng(0).normal(size=(600, 3)))
    env = {**os.environ, "COLUMNS": "60"}  # a narrow terminal must not wrap the line
    r = subprocess.run([sys.executable, "-m", "regpn", "predict", str(cloud), "--checkpoint", str(evil)],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2 and r.stdout == "" and not target.exists()
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: checkpoint ") and "io.open" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
