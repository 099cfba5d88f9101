"""The third shipped regressor (regpn/weights/parts.safetensors, `parts` preset: csgfit's free-form part bodies, seen turned
about z and at per-axis extent 1) on a freshly generated parts test set (seed never used in training).

Measured on this set (300 clouds, seed 4343) with the parts 1.1.0 weights: top-1 m on the sided families
(polygons, stars, toothed discs) with m <= 12 0.940 (top-3 0.987), the training set's most common m 0.08; m 13 ... 24
is harder at 512 points (top-1 0.31, top-3 0.75): csgfit tries the top 3 and its measured harmonic beside them.
On the first 200 clouds (the test's): top-1 0.939 for m <= 12, top-3 0.887 over all sided ones; every rounded
rectangle m = 4.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import regpn
from regpn.params import get_preset
from regpn.synth import SynthConfig, generate_split

N = 200


@pytest.fixture(scope="module")
def reg():
    return regpn.load_default("parts")


@pytest.fixture(scope="module")
def fresh():
    data = generate_split(SynthConfig(preset="parts", spin=True, box_normalize=True), N, 4343, "test")
    return data["points"], data["params"], data["family"]


def test_parts_weights_are_described(reg):
    meta = json.loads((regpn.checkpoint.WEIGHTS_DIR / "parts.json").read_text())
    assert meta["preset"] == "parts" and meta["model"] == "regpn_plus" and meta["total_train_seconds"] <= 3600
    assert (regpn.checkpoint.WEIGHTS_DIR / "parts.safetensors").stat().st_size < 8e6
    assert reg.preset.name == "parts" and reg.model.C == 24


def test_parts_network_knows_m_up_to_12(reg, fresh):
    pts, true, fam = fresh
    _, ms, probs = reg.predict_symmetry(pts, k=3)
    m = true[:, 0].round().astype(int)
    names = get_preset("parts").family_names()
    sided = np.isin(fam, [names.index(f) for f in ("polygon", "star", "toothed")])
    upto12 = sided & (m <= 12)
    top1 = float(np.mean(ms[upto12, 0] == m[upto12]))
    common = np.bincount(get_preset("parts").sample(4000, np.random.default_rng(7))[0][:, 0].astype(int)).argmax()
    baseline = float(np.mean(m[upto12] == common))
    assert upto12.sum() >= 60 and top1 >= THRESHOLD_TOP1 and top1 >= baseline + 0.6, (top1, baseline)
    assert float(np.mean((ms[sided] == m[sided, None]).any(1))) >= THRESHOLD_TOP3_ALL
    assert np.all(ms[fam == names.index("rounded"), 0] == 4)


THRESHOLD_TOP1 = 0.85
THRESHOLD_TOP3_ALL = 0.8
