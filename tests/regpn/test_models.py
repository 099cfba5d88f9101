"""The model contract (regpn.models.base.SupershapeRegressor), run for every registered model,
plus the target codec and losses of regpn.losses."""
import numpy as np
import pytest
import torch

from regpn.losses import TargetCodec, radial_residual_loss, symmetry_cross_entropy, symmetry_support
from regpn.models import MODELS, SupershapeRegressor, build_model, list_models
from regpn.models.layers import SetAbstraction
from regpn.params import get_preset

torch.set_num_threads(1)

_TINY_PN2 = dict(width=0.125, npoint1=32, npoint2=8, nsample1=8, nsample2=8, head=(32, 16))
#: A tiny config per registered model (a new model must add one here).
TINY = {
    "pointnet_mo": dict(mlp=(16, 32, 64), head=(32, 16)),
    "pointnet_mt": dict(mlp=(16, 32, 64), head=(16,)),
    "regpn": dict(_TINY_PN2),
    "regpn_plus": dict(_TINY_PN2, geo_points=64),
}
NAMES = list_models()


def _batch(B=4, N=512, seed=0, preset="paper"):
    """Fixed clouds (ellipsoid-like, size tied to the params) and their raw parameter targets."""
    rng = np.random.default_rng(seed)
    params, _ = get_preset(preset).sample(B, rng)
    d = rng.normal(size=(B, N, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    axes = 1.0 + params[:, [1, 5, 0]] / np.array([110.0, 110.0, 9.0])
    return torch.tensor(d * axes[:, None], dtype=torch.float32), torch.tensor(params, dtype=torch.float32)


def _tiny(name, seed=0, **kw):
    torch.manual_seed(seed)
    return build_model(name, **{**TINY[name], **kw})


def test_registry():
    assert set(NAMES) == {"pointnet_mo", "pointnet_mt", "regpn", "regpn_plus"} <= set(MODELS)
    assert set(TINY) == set(NAMES), "every registered model needs a TINY config in this file"
    with pytest.raises(KeyError):
        build_model("nope")


@pytest.mark.parametrize("name", NAMES)
def test_forward_loss_backward_decode(name):
    model = _tiny(name)
    assert isinstance(model, SupershapeRegressor) and model.name == name
    x, t = _batch()
    out = model(x)
    assert isinstance(out, dict) and out
    for key, v in out.items():
        assert v.shape[0] == 4 and torch.isfinite(v).all(), key
    if model.classifies_symmetry:
        assert out["m_logits"].shape == (4, 9) and out["M_logits"].shape == (4, 9)
    else:
        assert out["params_norm"].shape == (4, 10)
    loss, parts = model.loss(out, t, x)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert parts["loss"] == pytest.approx(loss.item(), rel=1e-6)
    assert all(isinstance(v, float) and np.isfinite(v) for v in parts.values())
    loss.backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    with torch.no_grad():
        p = model.decode(model(x))
    assert p.shape == (4, 10) and p.dtype.is_floating_point
    lo, hi = (torch.tensor(b, dtype=p.dtype) for b in get_preset("paper").bounds_array().T)
    assert bool(((p >= lo - 1e-4) & (p <= hi + 1e-4)).all())
    assert torch.all(p[:, 8:] == 1.0)  # constant a, b of the paper preset decode exactly
    if model.classifies_symmetry:
        sym = p[:, [0, 4]]
        assert torch.equal(sym, sym.round()) and bool(((sym >= 1) & (sym <= 9)).all())


@pytest.mark.parametrize("name", NAMES)
def test_topk_symmetry(name):
    model = _tiny(name).eval()
    x, _ = _batch()
    with torch.no_grad():
        out = model(x)
        cand = model.topk_symmetry(out, 2)
        dec = model.decode(out)
    K = 4 if model.classifies_symmetry else 1
    assert cand.pairs.shape == (4, K, 2) and cand.pairs.dtype == torch.long
    assert cand.scores.shape == (4, K)
    assert bool(((cand.pairs >= 1) & (cand.pairs <= 9)).all())
    assert bool((cand.scores[:, :-1] >= cand.scores[:, 1:]).all()) and bool((cand.scores.sum(1) <= 1 + 1e-5).all())
    # the best candidate is the decoded (rounded) m, M
    assert torch.equal(cand.pairs[:, 0], dec[:, [0, 4]].round().clamp(1, 9).long())
    if model.classifies_symmetry:  # brute force over the 81 pairs
        joint = out["m_logits"].softmax(-1)[:, :, None] * out["M_logits"].softmax(-1)[:, None, :]
        for b in range(4):
            ref = sorted(((float(joint[b, i, j]), (i + 1, j + 1)) for i in range(9) for j in range(9)), reverse=True)[:K]
            assert [tuple(pq) for pq in cand.pairs[b].tolist()] == [pq for _, pq in ref]
            np.testing.assert_allclose(cand.scores[b].numpy(), [s for s, _ in ref], rtol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_overfits_tiny_batch(name):
    model = _tiny(name).train()
    x, t = _batch(B=8, seed=1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        loss, _ = model.loss(model(x), t, x)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-3:]) < 0.5 * np.mean(losses[:3]), losses


@pytest.mark.parametrize("name", NAMES)
def test_rebuild_from_config_and_batch_independence(name):
    model = _tiny(name).train()
    x, t = _batch(B=8, seed=2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    for _ in range(3):  # non-trivial BatchNorm running statistics
        loss, _ = model.loss(model(x), t, x)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    clone = build_model(model.name, **model.config)
    assert clone.config == model.config
    clone.load_state_dict(model.state_dict())
    clone.eval()
    with torch.no_grad():
        a, b = model(x), clone(x)
        part = model(x[2:5])
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
        torch.testing.assert_close(part[key], a[key][2:5], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_deterministic_for_a_seed(name):
    x, _ = _batch()
    outs = []
    for _ in range(2):
        model = _tiny(name, seed=7).train()
        torch.manual_seed(3)
        outs.append(model(x))
    for key in outs[0]:
        assert torch.equal(outs[0][key], outs[1][key])
    other = _tiny(name, seed=8).train()(x)
    assert not all(torch.equal(outs[0][k], other[k]) for k in other)


def test_paper_size_and_width():
    paper = build_model("regpn", paper_size=True)
    assert paper.config["width"] == 1.0 and paper.config["npoint1"] == 256 and paper.config["npoint2"] == 64
    assert 6.0e6 < paper.n_parameters() < 7.5e6
    half = build_model("regpn")
    assert 1.0e6 < half.n_parameters() < 2.5e6
    assert build_model("regpn", paper_size=True, npoint1=200).config["npoint1"] == 200  # explicit wins
    plus = build_model("regpn_plus", paper_size=True)
    assert plus.config["width"] == 1.0
    short = build_model("regpn_plus", width=0.25, nsample=8)
    assert short.config["nsample1"] == short.config["nsample2"] == 8 and "nsample" not in short.config
    assert build_model(short.name, **short.config).config == short.config
    pn = build_model("pointnet_mo", width=0.5)
    assert pn.config["mlp"] == [32, 64, 512] and pn.config["head"] == [256, 128]
    assert build_model("pointnet_mo", **pn.config).config == pn.config  # width not applied twice
    with pytest.raises(TypeError):
        build_model("regpn", not_an_option=1)


def test_set_abstraction_first_layer_before_grouping_is_exact():
    torch.manual_seed(0)
    sa = SetAbstraction(16, 0.8, 8, 5, (8, 16)).double().train()  # float64: no max-pool near-ties
    xyz = torch.randn(3, 64, 3, dtype=torch.float64)
    f = torch.randn(3, 64, 5, dtype=torch.float64, requires_grad=True)
    (c1, y1), (c2, y2) = sa(xyz, f), sa.forward_reference(xyz, f)
    torch.testing.assert_close(c1, c2, rtol=0, atol=0)
    torch.testing.assert_close(y1, y2, rtol=1e-10, atol=1e-10)
    g1 = torch.autograd.grad(y1.square().sum(), [f, sa.mlp.first_weight])
    g2 = torch.autograd.grad(y2.square().sum(), [f, sa.mlp.first_weight])
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10)


def test_set_abstraction_blocks_without_autograd_are_exact(monkeypatch):
    """Without autograd the centres run in cache-sized blocks: the same output as one block / the reference."""
    import regpn.models.layers as layers

    torch.manual_seed(1)
    sa = SetAbstraction(24, 0.8, 8, 5, (8, 16)).double().eval()
    xyz = torch.randn(3, 64, 3, dtype=torch.float64)
    f = torch.randn(3, 64, 5, dtype=torch.float64)
    with torch.no_grad():
        whole = sa(xyz, f)[1]
        monkeypatch.setattr(layers, "BLOCK_ROWS", 3 * 8 * 5)  # blocks of 5 centres, the last one of 4
        blocked = sa(xyz, f)[1]
        ref = sa.forward_reference(xyz, f)[1]
    torch.testing.assert_close(blocked, whole, rtol=0, atol=0)
    torch.testing.assert_close(blocked, ref, rtol=1e-10, atol=1e-10)


# -- regpn.losses ----------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["paper", "wide", "industrial"])
@pytest.mark.parametrize("log_exponents", [False, True])
def test_codec_round_trip(preset, log_exponents):
    codec = TargetCodec(preset, log_exponents=log_exponents)
    raw, _ = get_preset(preset).sample(64, np.random.default_rng(0))
    u = codec.encode(raw)
    assert u.shape == (64, 10) and u.min() >= -1e-12 and u.max() <= 1 + 1e-12
    assert np.all(u[:, ~codec.mask] == 0)
    np.testing.assert_allclose(codec.decode(u), raw, rtol=1e-12, atol=1e-9)
    ut = codec.encode(torch.tensor(raw))
    assert isinstance(ut, torch.Tensor)
    np.testing.assert_allclose(ut.numpy(), u, atol=1e-12)
    np.testing.assert_allclose(codec.decode(ut).numpy(), raw, rtol=1e-12, atol=1e-9)
    # constants decode to their constant whatever the network says
    np.testing.assert_array_equal(codec.decode(np.full((1, 10), 0.7))[0, ~codec.mask], codec.lo[~codec.mask])


def test_codec_formulas():
    lin, log = TargetCodec("paper"), TargetCodec("paper", log_exponents=True)
    s = np.array([[5, 20, 15, 110, 1, 50, 60, 70, 1, 1]], dtype=float)
    assert lin.encode(s)[0, 1] == pytest.approx((20 - 15) / 95)
    assert lin.encode(s)[0, 0] == pytest.approx(0.5)
    assert log.encode(s)[0, 1] == pytest.approx((np.log(20) - np.log(15)) / (np.log(110) - np.log(15)))
    assert log.encode(s)[0, 0] == pytest.approx(0.5)  # m stays linear
    assert list(lin.mask) == [True] * 8 + [False, False]
    assert lin.decode(np.array([[-1.0] * 10]))[0, 1] == 15.0  # clamped to the support
    t = torch.zeros(2, 10, requires_grad=True)
    log.decode(t)[:, 1:4].sum().backward()
    assert bool((t.grad[:, 1:4] > 0).all())


def test_symmetry_cross_entropy_support_and_smoothing():
    logits = torch.randn(5, 9)
    values = torch.tensor([1.0, 4, 9, 2, 5])
    ref = torch.nn.functional.cross_entropy(logits, (values - 1).long())
    torch.testing.assert_close(symmetry_cross_entropy(logits, values), ref)
    ref_ls = torch.nn.functional.cross_entropy(logits, (values - 1).long(), label_smoothing=0.1)
    torch.testing.assert_close(symmetry_cross_entropy(logits, values, label_smoothing=0.1), ref_ls)
    only4 = torch.as_tensor(symmetry_support(4, 4))
    assert float(symmetry_cross_entropy(logits, torch.full((5,), 4.0), only4, 0.1)) == pytest.approx(0, abs=1e-6)
    assert list(symmetry_support(3, 8)) == [False, False, True, True, True, True, True, True, False]


def _decoded(preset):
    """A tiny regpn_plus of ``preset`` on a fixed batch: (model, forward output, decoded, top-3 pairs, loss parts)."""
    model = _tiny("regpn_plus", preset=preset).eval()
    x, t = _batch(preset=preset)
    with torch.no_grad():
        out = model(x)
        _, parts = model.loss(out, t, x)
        return model, out, model.decode(out), model.topk_symmetry(out, 3), parts


def test_industrial_preset_masks_symmetry_classes():
    _, _, p, cand, parts = _decoded("industrial")
    assert torch.all(p[:, 4] == 4) and bool(((p[:, 0] >= 3) & (p[:, 0] <= 8)).all())
    assert cand.pairs.shape[1] == 6 and torch.all(cand.pairs[..., 1] == 4)  # 6 m classes x 1 M class
    assert parts["ce_M"] == pytest.approx(0.0, abs=1e-6)


# -- geometric loss (needs regpn.supershape) --------------------------------------------------------
def test_radial_residual_loss_and_geo_term():
    supershape = pytest.importorskip("regpn.supershape")
    raw, _ = get_preset("paper").sample(3, np.random.default_rng(5))
    pts = torch.tensor(np.stack([supershape.sample_surface(p, 256, seed=i) for i, p in enumerate(raw)]))
    params = torch.tensor(raw)
    assert float(radial_residual_loss(pts, params)) < 1e-6  # exact surface points
    assert float(radial_residual_loss(pts * 1.1, params)) == pytest.approx(0.1 / 1.1, rel=1e-3)
    wrong = params.clone()
    wrong[:, 1] = 15.0  # n1 -> the range's low end
    wrong.requires_grad_(True)
    loss = radial_residual_loss(pts, wrong)
    loss.backward()
    assert loss.item() > 1e-3 and torch.isfinite(wrong.grad).all() and float(wrong.grad[:, 1:4].abs().sum()) > 0
    # in the model: the geo part is logged, weighted, and moves the exponent heads
    model = _tiny("regpn_plus", geo_weight=1.0).train()
    x, t = pts.float(), params.float()
    out = model(x)
    _, with_geo = model.loss(out, t, x)
    _, no_points = model.loss(out, t, None)
    assert "geo" in with_geo and "geo" not in no_points
    assert with_geo["loss"] == pytest.approx(no_points["loss"] + with_geo["geo"], rel=1e-5)
    geo_only = _tiny("regpn_plus", geo_weight=1.0, exp_weight=0.0)
    out = geo_only(x)
    loss, parts = geo_only.loss(out, t, x)
    g = torch.autograd.grad(loss - parts["ce_m"] - parts["ce_M"], out["exponents_norm"])[0]
    assert float(g.abs().sum()) > 0


def test_parts_preset_classifier_has_24_classes():
    model, out, p, cand, parts = _decoded("parts")
    assert out["m_logits"].shape[-1] == 24 and model.C == 24
    assert torch.all(p[:, 4] == 4) and bool(((p[:, 0] >= 3) & (p[:, 0] <= 24)).all())
    assert bool((cand.pairs[..., 0] <= 24).all()) and torch.all(cand.pairs[..., 1] == 4)
    assert np.isfinite(parts["loss"])


def test_fold_makes_the_encoder_flip_invariant():
    """fold="yz" drops the signs of y and z (exact symmetries of the paper preset): any y / z flip of the
    input gives the same outputs exactly; without the fold it does not; the fold is in the config (a
    checkpoint rebuilds it) and old configs without it keep every sign."""
    x, _ = _batch(B=3, seed=5)
    folded = _tiny("regpn_plus", seed=1, fold="yz").eval()
    plain = _tiny("regpn_plus", seed=1).eval()
    assert folded.config["fold"] == "yz" and "fold" not in plain.config
    with torch.no_grad():
        ref, ref_plain = folded(x), plain(x)
        for signs in ([1, -1, 1], [1, 1, -1], [1, -1, -1]):
            xf = x * torch.tensor(signs, dtype=x.dtype)
            out, out_plain = folded(xf), plain(xf)
            for key in ref:
                assert torch.equal(out[key], ref[key])
            assert not torch.allclose(out_plain["M_logits"], ref_plain["M_logits"])
    clone = build_model(folded.name, **folded.config)
    assert clone.encoder.fold == [1, 2]
    with pytest.raises(ValueError, match="fold"):
        build_model("regpn_plus", **TINY["regpn_plus"], fold="yw")
