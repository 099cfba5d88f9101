"""regpn.synth / regpn.params presets: seeded, disjoint, files as documented, corruptions behave."""
from __future__ import annotations

import json

import numpy as np
import pytest

from regpn import supershape as ss
from regpn.params import PARAM_NAMES, get_preset
from regpn.synth import SynthConfig, generate_split, make_object, object_rng, read_ply_ascii, write_dataset


def test_presets_sample_within_bounds_and_seeded():
    for name in ("paper", "wide", "industrial"):
        pr = get_preset(name)
        a, fa = pr.sample(500, np.random.default_rng(0))
        b, _ = pr.sample(500, np.random.default_rng(0))
        assert np.array_equal(a, b)
        bnd = pr.bounds_array()
        assert np.all(a >= bnd[:, 0] - 1e-12) and np.all(a <= bnd[:, 1] + 1e-12)
        assert set(np.unique(fa)) == set(range(len(pr.family_names())))
    paper, _ = get_preset("paper").sample(2000, np.random.default_rng(1))
    assert set(np.unique(paper[:, 0])) == set(range(1, 10)) and np.all(paper[:, 8:] == 1)
    assert paper[:, 1].min() >= 15 and paper[:, 1].max() <= 110


def test_industrial_families_are_what_they_say():
    pr = get_preset("industrial")
    p, fam = pr.sample(300, np.random.default_rng(2))
    names = pr.family_names()
    cyl = p[fam == names.index("cylinder")]
    assert np.all(cyl[:, 1:4] == 2) and np.all(cyl[:, 5] >= 40)
    box = p[fam == names.index("box")]
    assert np.all(box[:, 1] == box[:, 2]) and np.all(box[:, 0] == 4)


def test_write_dataset_layout_and_determinism(tmp_path):
    cfg = SynthConfig(preset="paper", points=64, pool=32)
    m1 = write_dataset(tmp_path / "a", cfg, n_train=20, n_test=6, seed=3, workers=1, show_progress=False)
    write_dataset(tmp_path / "b", cfg, n_train=20, n_test=6, seed=3, workers=2, show_progress=False)
    assert m1["sizes"] == {"train": 18, "val": 2, "test": 6}
    for split in ("train", "val", "test"):
        za, zb = np.load(tmp_path / "a" / f"{split}.npz"), np.load(tmp_path / "b" / f"{split}.npz")
        assert np.array_equal(za["points"], zb["points"]) and np.array_equal(za["params"], zb["params"])
        assert (tmp_path / "a" / split / "labels.csv").read_text() == (tmp_path / "b" / split / "labels.csv").read_text()
    z = np.load(tmp_path / "a" / "train.npz")
    assert z["points"].shape == (18, 64, 3) and z["pool"].shape == (18, 96, 3)
    assert np.array_equal(z["pool"][:, :64], z["points"])
    assert "pool" not in np.load(tmp_path / "a" / "test.npz").files
    # PLY = the cached points (6 decimals), labels = the params
    ply = read_ply_ascii(tmp_path / "a" / "train" / "000003.ply")
    np.testing.assert_allclose(ply, z["points"][3], atol=1e-6)
    header = (tmp_path / "a" / "train" / "000003.ply").read_text().splitlines()[:8]
    assert header[1] == "format ascii 1.0" and "element vertex 64" in header
    lab = (tmp_path / "a" / "train" / "labels.csv").read_text().splitlines()
    assert lab[0] == "id," + ",".join(PARAM_NAMES) and len(lab) == 19
    # points on the labelled surfaces
    for i in range(3):
        assert np.max(np.abs(ss.inside_outside(z["points"][i].astype(np.float64), z["params"][i]))) < 1e-5
    # splits use disjoint seed streams
    te = np.load(tmp_path / "a" / "test.npz")["params"]
    assert not np.any(np.all(np.isclose(te[:, None, :], z["params"][None]), axis=-1))
    assert json.loads((tmp_path / "a" / "meta.json").read_text())["config"]["preset"] == "paper"


def test_corruptions():
    p = np.array([4, 2, 2, 2, 4, 2, 2, 2, 1, 1.0])  # unit sphere
    clean = make_object(p, SynthConfig(points=2000), object_rng(0, "test", 0))
    np.testing.assert_allclose(np.linalg.norm(clean, axis=1), 1.0, atol=1e-9)
    noisy = make_object(p, SynthConfig(points=2000, noise=0.01), object_rng(0, "test", 0))
    dev = np.linalg.norm(noisy, axis=1) - 1.0
    assert np.std(dev) == pytest.approx(0.01 * 2 * np.sqrt(3), rel=0.15)  # sigma = 1 % of the diag (2√3)
    part = make_object(p, SynthConfig(points=2000, partial=0.3), object_rng(0, "test", 0))
    # a cut by a plane leaves a cap-free side: the spread along some direction shrinks
    assert part.shape == (2000, 3)
    ext = np.ptp(part @ np.linalg.svd(part - part.mean(0))[2].T, axis=0)
    assert ext.min() < 1.8
    out = make_object(p, SynthConfig(points=2000, outliers=0.05), object_rng(0, "test", 0))
    assert np.mean(np.abs(np.linalg.norm(out, axis=1) - 1) > 1e-6) == pytest.approx(0.05, abs=0.01)


def test_generate_split_object_seeds_independent_of_chunking():
    cfg = SynthConfig(points=16)
    a = generate_split(cfg, 70, 5, "train", workers=1)["points"]
    params = generate_split(cfg, 70, 5, "train")["params"]
    one = make_object(params[69], cfg, object_rng(5, "train", 69)).astype(np.float32)
    np.testing.assert_array_equal(a[69], one)


def test_spin_and_box_normalize_give_csgfits_cluster_frame():
    """A pentagon prism turned about z at random and scaled to per-axis half-extent 1 around its box centre; the
    spin changes the section's phase, not the surface (the turn about z is undone by the seeded angle)."""
    from regpn import supershape as ss

    p = np.array([5, 40.0, 40.0, 40.0, 4, 100.0, 100.0, 100.0, 1, 1])
    cfg = SynthConfig(preset="parts", points=1500, spin=True, box_normalize=True)
    a = make_object(p, cfg, object_rng(3, "test", 0))
    np.testing.assert_allclose(a.min(0), -1.0, atol=1e-9)
    np.testing.assert_allclose(a.max(0), 1.0, atol=1e-9)
    b = make_object(p, cfg, object_rng(3, "test", 1))
    plain = make_object(p, SynthConfig(preset="parts", points=1500), object_rng(3, "test", 0))
    ang = lambda q: np.sort(np.arctan2(q[:, 1], q[:, 0])[np.argsort(-np.hypot(q[:, 0], q[:, 1]))[:5]] % (2 * np.pi / 5))
    assert not np.allclose(ang(a), ang(b), atol=0.05)  # two objects, two phases
    assert np.max(np.abs(ss.inside_outside(plain, p))) < 1e-5  # without the options: the supershape itself
    np.testing.assert_array_equal(make_object(p, cfg, object_rng(3, "test", 0)), a)  # seeded


def test_parts_preset_needs_24_symmetry_classes():
    from regpn.params import MAX_SYMMETRY, get_preset

    parts = get_preset("parts")
    assert parts.n_symmetry == 24 and parts.bounds("m") == (3.0, 24.0) and parts.bounds("M") == (4.0, 4.0)
    assert get_preset("paper").n_symmetry == get_preset("industrial").n_symmetry == MAX_SYMMETRY == 9
    params, fam = parts.sample(2000, np.random.default_rng(0))
    names = parts.family_names()
    star = params[fam == names.index("star")]
    assert star[:, 0].max() <= 12 and np.all(star[:, 1] <= 4.0) and np.all(star[:, 2] >= 4.0)
    assert np.all(params[fam == names.index("rounded"), 0] == 4)
