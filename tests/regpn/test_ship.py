"""regpn.recipes + regpn.ship: the recipes are the shipped weights' record, and a scaled recipe runs end to end."""
from __future__ import annotations

import datetime
import json

import numpy as np
import pytest
import torch

from regpn.checkpoint import WEIGHTS_DIR, load_checkpoint
from regpn.models import build_model
from regpn.predict import Regressor
from regpn.recipes import RECIPES, get_recipe, resolve_recipe
from regpn.ship import code_commit, ensure_dataset, ship
from regpn.weights_io import export_checkpoint

SCALE = 0.001


@pytest.mark.parametrize("name", sorted(RECIPES))
def test_recipe_is_the_shipped_weights_record(name):
    meta = json.loads((WEIGHTS_DIR / f"{name}.json").read_text())
    r = resolve_recipe(name)
    t = r["train"]
    # generator fields added after the weights were made are recorded at their defaults (spin, box_normalize)
    defaults = _plain_synth_defaults()
    for ds in meta["recipe_config"]["datasets"].values():
        ds["config"] = {**defaults, **ds["config"]}
    assert meta["recipe"] == name and meta["recipe_config"] == r and meta["version"] == r["version"]
    assert meta["data_seeds"] == {k: v["seed"] for k, v in r["datasets"].items()}
    # what the training run recorded (before the recipes existed) is what the recipe sets
    head = r.get("profile_head")
    head_kwargs = {"profile_bins": head["bins"], "profile_hidden": head["hidden"],
                   "profile_backbone": head["backbone"]} if head else {}
    assert meta["model"] == t["model"] and meta["config"] == build_model(t["model"], preset=meta["preset"],
                                                                         **t["model_kwargs"], **head_kwargs).config
    if head:  # the head's own record; with an earlier backbone kept, that backbone's record too
        assert meta["profile_head"]["config"] == head
        assert meta["profile_head"]["head_seconds"] <= head["time_budget"] + 15.0  # + the val split, the export
        if "backbone" in meta:
            assert meta["backbone"]["train_config"] == meta["train_config"]
            assert meta["train_seconds"] == pytest.approx(meta["backbone"]["train_seconds"]
                                                          + meta["profile_head"]["head_seconds"])
    assert meta["data"] == f"data/{t['data']}" and meta["seed"] == t["seed"]
    assert r["datasets"][t["data"]]["config"]["preset"] == meta["preset"]
    tc = meta["train_config"]
    assert tc["extra_data"] == [f"data/{n}" for n in t["extra_data"]]
    assert {**{"flips": False}, **tc["augment"]} == t["augment"]  # flips did not exist yet for industrial
    assert {k: tc[k] for k in ("epochs", "batch", "lr", "threads", "time_budget")} == \
        {k: t[k] for k in ("epochs", "batch", "lr", "threads", "time_budget")}
    assert meta["total_train_seconds"] <= t["time_budget"] + 1.0  # the budget is checked after each step


def _plain_synth_defaults() -> dict:
    from dataclasses import asdict

    from regpn.synth import SynthConfig

    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(SynthConfig()).items()}


def test_default_recipe_data_sets():
    ds = resolve_recipe("default")["datasets"]
    assert {k: (v["train"], v["test"], v["seed"], v["config"]["pool"]) for k, v in ds.items()} == {
        "paper": (9300, 2300, 0, 1536), "paper_extra": (24000, 0, 1, 1536), "paper_extra2": (24000, 0, 2, 1536)}


def test_resolve_checks_and_scales():
    small = resolve_recipe("default", scale=SCALE)
    assert small["datasets"]["paper"]["train"] == 10 and small["datasets"]["paper_extra"]["train"] == 24
    assert small["datasets"]["paper_extra"]["test"] == 0 and small["train"]["epochs"] == 1
    assert small["train"]["time_budget"] == pytest.approx(3.6)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="scale"):
            resolve_recipe("default", scale=bad)
    with pytest.raises(ValueError, match="unknown recipe 'nope'"):
        resolve_recipe("nope")


def test_scaled_recipe_end_to_end(tmp_path):
    work, out = tmp_path / "work", tmp_path / "out"
    meta = ship("default", work_dir=work, out_dir=out, scale=SCALE, workers=1, show_progress=False)
    reg = Regressor.from_checkpoint(out / "default.safetensors")
    assert reg.meta == meta == json.loads((out / "default.json").read_text())
    assert reg.predict(np.load(work / "data" / "paper-x0.001" / "test.npz")["points"][0]).shape == (10,)
    assert meta["version"] == get_recipe("default")["version"] and meta["recipe"] == "default" and meta["commit"] == code_commit()
    assert meta["date"] == datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    assert meta["recipe_config"] == resolve_recipe("default", scale=SCALE)
    assert meta["data_seeds"] == {"paper": 0, "paper_extra": 1, "paper_extra2": 2}
    assert meta["data"] == "data/paper-x0.001" and meta["seed"] == 4 and meta["storage"] == "float16"
    assert meta["train_config"]["extra_data"] == ["data/paper_extra-x0.001", "data/paper_extra2-x0.001"]
    assert meta["steps"] >= 1 and meta["train_seconds"] > 0
    # the recipe's profile head of M, trained on the run's best checkpoint: one draw of each training object
    head = meta["profile_head"]
    assert meta["config"]["profile_bins"] == head["config"]["bins"] == 32
    assert head["train_clouds"] == 9 + 24 + 24 and head["head_seconds"] > 0
    assert meta["train_seconds"] >= head["head_seconds"]
    assert reg.model.profile_head is not None
    assert str(tmp_path) not in (out / "default.json").read_text()  # no machine paths in the record
    for name, seed in meta["data_seeds"].items():
        assert json.loads((work / "data" / f"{name}-x0.001" / "meta.json").read_text())["seed"] == seed
    # a second call makes nothing and trains nothing: a finished run is exported again as it is
    before = load_checkpoint(out / "default.safetensors", require=())
    (work / "runs" / "default-x0.001" / "summary.json").unlink()  # an unfinished run resumes from last.safetensors
    again = ship("default", work_dir=work, out_dir=out, scale=SCALE, workers=1, show_progress=False)
    after = load_checkpoint(out / "default.safetensors", require=())
    assert again["steps"] == meta["steps"] and again["epoch"] == meta["epoch"]
    assert all(torch.equal(before["state_dict"][k], v) for k, v in after["state_dict"].items())
    # exported weights kept as the backbone (as 1.3.0 kept 1.2.0's): a head trained on them, their record kept
    bb = work / "backbones" / "bb.safetensors"
    own = export_checkpoint(work / "runs" / "default-x0.001" / "best.safetensors", bb, meta={"version": "0.0.1"},
                            relative_to=work)
    kept = ship("default", work_dir=work, out_dir=tmp_path / "kept", scale=SCALE, workers=1, show_progress=False,
                backbone=bb)
    assert (work / "runs" / "default-x0.001-on-backbone" / "profile_summary.json").is_file()
    assert kept["backbone"]["weights"] == "backbones/bb.safetensors" and kept["backbone"]["version"] == "0.0.1"
    assert kept["backbone"]["train_config"] == kept["train_config"] == own["train_config"]
    assert kept["backbone"]["epoch"] == own["epoch"] and kept["seed"] == own["seed"] == 4
    assert kept["data"] == own["data"] == "data/paper-x0.001"
    assert kept["train_seconds"] == pytest.approx(own["train_seconds"] + kept["profile_head"]["head_seconds"])
    kreg = Regressor.from_checkpoint(tmp_path / "kept" / "default.safetensors")
    assert kreg.model.profile_head is not None
    bb_state = load_checkpoint(bb, require=())["state_dict"]  # the backbone's weights, the head's beside them
    kept_state = load_checkpoint(tmp_path / "kept" / "default.safetensors", require=())["state_dict"]
    assert all(torch.equal(kept_state[k], v) for k, v in bb_state.items())
    assert any(k.startswith("profile_head.") for k in kept_state) and len(kept_state) > len(bb_state)


def test_ship_refuses_to_mix_or_overwrite(tmp_path):
    with pytest.raises(ValueError, match="out-dir"):  # a scaled run never replaces the shipped weights
        ship("default", work_dir=tmp_path, scale=SCALE, show_progress=False)
    spec = resolve_recipe("industrial", scale=SCALE)["datasets"]["industrial"]
    folder = tmp_path / "data" / "industrial"
    assert ensure_dataset(folder, spec, workers=1, show_progress=False)
    assert not ensure_dataset(folder, spec, workers=1, show_progress=False)  # there already
    with pytest.raises(ValueError, match="holds another data set .*seed"):
        ensure_dataset(folder, {**spec, "seed": 5}, workers=1, show_progress=False)
