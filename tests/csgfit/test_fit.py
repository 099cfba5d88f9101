"""csgfit.fit: box / cylinder / sphere / free supershape recovered from their own surface samples."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from csgfit.csg.tree import FitStats
from csgfit.fit import BOX_SHAPE, CYLINDER_SHAPE, SPHERE_SHAPE, fit_primitive, fit_starts
from csgfit.csg.primitives import Primitive
from regpn import supershape as ss
from regpn.params import TEMPLATES

ROT = Rotation.from_rotvec([0.4, -0.3, 0.6]).as_matrix()
T = np.array([12.0, -3.0, 5.0])


def _posed_samples(shape, scale, n=3000, seed=0, noise=0.0):
    pts, nrm = ss.sample_surface(shape, n, seed=seed, return_normals=True)
    scale = np.asarray(scale, float)
    P = (pts * scale) @ ROT.T + T
    N = (nrm / scale) @ ROT.T
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    if noise:
        P = P + np.random.default_rng(seed + 1).normal(0, noise, P.shape)
    return P, N


def _axes_match(R_fit, R_true, axis_tol=0.01):
    """Every fitted axis is parallel to some true axis (boxes are symmetric under axis permutations)."""
    M = np.abs(R_fit.T @ R_true)
    return np.all(M.max(1) > 1 - axis_tol)


def _sorted_extent(prim):
    return np.sort(prim.scale)


def test_box_recovered_within_one_percent():
    P, N = _posed_samples(BOX_SHAPE, [4.0, 2.0, 1.0])
    res = fit_primitive(P, N, hint="plane", regressor=None)
    prim = res.primitive
    assert isinstance(prim, Primitive) and prim.kind == "box"
    assert np.allclose(prim.translation, T, atol=0.01 * 4.0)
    assert np.allclose(_sorted_extent(prim), [1.0, 2.0, 4.0], rtol=0.01)
    assert _axes_match(prim.matrix, ROT)
    assert isinstance(res.stats, FitStats) and res.stats.points == len(P)
    assert res.stats.coverage > 0.99 and res.rmse < 1e-3


def test_cylinder_recovered_with_the_axis_from_the_hint():
    P, N = _posed_samples(CYLINDER_SHAPE, [1.5, 1.5, 3.0])
    hint = SimpleNamespace(kind="cylinder", params=SimpleNamespace(axis=ROT[:, 2] + [0.01, 0.0, 0.0]))
    res = fit_primitive(P, N, hint=hint, regressor=None)
    prim = res.primitive
    assert prim.kind == "cylinder"
    assert np.allclose(prim.translation, T, atol=0.01 * 3.0)
    assert prim.scale[0] == pytest.approx(1.5, rel=0.01) and prim.scale[1] == pytest.approx(1.5, rel=0.01)
    assert prim.scale[2] == pytest.approx(3.0, rel=0.01)
    assert abs(prim.matrix[:, 2] @ ROT[:, 2]) > 0.9999  # the slightly-off hint axis was corrected by the tilt
    assert res.evaluations < 200


def test_cylinder_without_hint_finds_its_axis_from_the_normals():
    P, N = _posed_samples(CYLINDER_SHAPE, [1.0, 1.0, 2.5], seed=3)
    res = fit_primitive(P, N, kinds=["cylinder"], regressor=None)
    assert abs(res.primitive.matrix[:, 2] @ ROT[:, 2]) > 0.9999
    assert res.primitive.scale[0] == pytest.approx(1.0, rel=0.01)


def test_sphere_recovered():
    P, N = _posed_samples(SPHERE_SHAPE, [2.5, 2.5, 2.5], seed=2, noise=0.005)
    res = fit_primitive(P, N, hint="sphere", regressor=None, noise=0.005)
    assert res.primitive.kind == "sphere"
    assert np.allclose(res.primitive.translation, T, atol=0.01 * 2.5)
    assert np.allclose(res.primitive.scale, 2.5, rtol=0.01)
    assert res.rmse == pytest.approx(0.005, rel=0.3)


def test_free_supershape_fits_a_rounded_box():
    shape = TEMPLATES["rounded_box"].copy()
    P, N = _posed_samples(shape, [3.0, 2.0, 1.5], seed=4)
    res = fit_primitive(P, N, kinds=["rounded_box"], regressor=None)
    diag = np.linalg.norm(P.max(0) - P.min(0))
    assert res.primitive.kind == "supershape"
    assert res.rmse < 2e-3 * diag
    n = res.primitive.shape[[1, 2, 3, 5, 6, 7]]
    assert np.all((n >= 0.5) & (n <= 100.0))


def test_multi_start_prefers_the_right_kind():
    P, N = _posed_samples(CYLINDER_SHAPE, [1.0, 1.0, 3.0], seed=5)
    res = fit_primitive(P, N, kinds=["box", "cylinder", "sphere"], regressor=None)
    assert res.primitive.kind == "cylinder"
    assert res.source.startswith("cylinder")


class _Raising:
    """A regressor whose prediction raises ``error``."""

    def __init__(self, error: BaseException):
        self.error = error

    def predict(self, clouds, refine=False):
        raise self.error

    def predict_symmetry(self, clouds, k=3, seed=0):
        raise self.error


def test_regressor_start_is_used():
    P, N = _posed_samples(TEMPLATES["rounded_box"], [2.0, 2.0, 2.0], seed=6)

    class Fixed:
        def predict(self, clouds, refine=False):
            assert clouds.shape == (1, 512, 3)
            return np.asarray([TEMPLATES["rounded_box"]])

    starts = fit_starts(P, N, kinds=["regressor"], regressor=Fixed())
    assert [s.source for s in starts] == ["regressor"]
    res = fit_primitive(P, N, kinds=["regressor"], regressor=Fixed())
    assert res.source == "regressor" and res.rmse < 1e-3 * 4


@pytest.mark.parametrize("error", [ValueError("clouds must have shape (B, N, 3)"),
                                   np.linalg.LinAlgError("singular matrix"), FloatingPointError("overflow")])
def test_a_regressor_failing_on_a_cluster_is_warned_and_noted_and_the_fit_goes_on(error):
    """The errors a prediction raises on a cluster it cannot handle (csgfit.fit.REGRESSOR_ERRORS): the rounded
    box stands in, with a FitWarning naming the cause and the same line as a note of the fit."""
    from csgfit.exceptions import FitWarning
    from csgfit.notes import collecting_notes

    P, N = _posed_samples(TEMPLATES["rounded_box"], [2.0, 2.0, 2.0], seed=6)
    with collecting_notes() as notes, pytest.warns(FitWarning, match="regressor failed") as caught:
        res = fit_primitive(P, N, kinds=["regressor"], regressor=_Raising(error))
    assert res.source == "template-rounded_box" and np.isfinite(res.rmse)
    assert len(notes) == 1 and type(error).__name__ in notes[0] and str(error) in notes[0]
    assert str(caught[0].message) == notes[0]


def test_a_regressor_returning_too_few_parameters_is_a_failure_on_the_cluster():
    from csgfit.exceptions import FitWarning

    class Short:
        def predict(self, clouds, refine=False):
            return np.ones((1, 7))

    P, N = _posed_samples(TEMPLATES["rounded_box"], [2.0, 2.0, 2.0], seed=6)
    with pytest.warns(FitWarning, match="7 parameters, not 10"):
        res = fit_primitive(P, N, kinds=["regressor"], regressor=Short())
    assert res.source == "template-rounded_box"


@pytest.mark.parametrize("error", [RuntimeError("a broken model"), AttributeError("a bug of ours"),
                                   KeyError("state_dict")])
def test_a_broken_regressor_is_not_swallowed(error):
    """Anything but REGRESSOR_ERRORS is a broken model or a bug: it propagates instead of a quietly worse fit."""
    P, N = _posed_samples(TEMPLATES["rounded_box"], [2.0, 2.0, 2.0], seed=6)
    with pytest.raises(type(error)):
        fit_primitive(P, N, kinds=["regressor"], regressor=_Raising(error))


def test_missing_shipped_weights_are_warned_and_noted(monkeypatch):
    from csgfit.exceptions import FitWarning
    from csgfit.fit import supershape_fit
    from csgfit.notes import collecting_notes

    monkeypatch.setattr(supershape_fit, "_shipped_default",
                        lambda: (None, "FileNotFoundError: shipped weights missing: default.safetensors"))
    P, N = _posed_samples(TEMPLATES["rounded_box"], [2.0, 2.0, 2.0], seed=6)
    with collecting_notes() as notes, pytest.warns(FitWarning, match="without the regressor"):
        res = fit_primitive(P, N, kinds=["regressor"], regressor="auto")
    assert res.source == "template-rounded_box"
    assert notes and "shipped weights missing" in notes[0]


def test_fit_settings_defaults_and_overrides():
    """FitSettings' defaults of pipeline keys are the schema's; keyword overrides give the same fit as the
    settings object they replace fields of; an unknown setting is a TypeError."""
    from csgfit.fit import FitConfig, FitSettings
    from pipelines.schema import defaults

    plain, schema = FitSettings(), defaults("fit", "regpn_refine")
    assert plain.exponent_max == schema["exponent_max"] and plain.regressor_points == schema["n_points"]
    stage = FitSettings.of_stage(FitConfig(multi_start=("box", "box", "cylinder")))
    assert stage.kinds == ("box", "cylinder") and stage.max_nfev == schema["refine_steps"]
    P, N = _posed_samples(BOX_SHAPE, [3.0, 1.0, 1.0], n=1500, seed=7)
    a = fit_primitive(P, N, FitSettings(kinds=("box",), max_nfev=20), regressor=None)
    b = fit_primitive(P, N, kinds=["box"], max_nfev=20, regressor=None)
    assert a.primitive == b.primitive and a.rmse == b.rmse
    with pytest.raises(TypeError):
        fit_primitive(P, N, regressor=None, no_such_setting=1)


def test_fit_is_deterministic():
    P, N = _posed_samples(BOX_SHAPE, [3.0, 1.0, 1.0], n=2500, seed=7)
    a = fit_primitive(P, N, kinds=["box", "cylinder"], regressor=None, seed=1)
    b = fit_primitive(P, N, kinds=["box", "cylinder"], regressor=None, seed=1)
    assert a.primitive == b.primitive and a.rmse == b.rmse


def test_too_few_points_is_an_error():
    with pytest.raises(ValueError):
        fit_primitive(np.zeros((3, 3)), regressor=None)


@pytest.mark.parametrize("seed", [0, 6, 7])
def test_flat_cluster_does_not_break_the_fit(seed):
    """A flat patch made the regressor start's thickness scale overflow to inf (ParameterError from
    to_primitive); the start is now kept unrefined and the fit returns finite primitives."""
    rng = np.random.default_rng(seed)
    n = 600
    pts = np.c_[rng.uniform(-1, 1, n) * rng.uniform(0.5, 3), rng.uniform(-1, 1, n), rng.normal(0, 1e-4, n)]
    nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
    for kinds in (["regressor"], None):
        res = fit_primitive(pts, nrm, kinds=kinds, seed=seed)
        assert np.all(np.isfinite(res.primitive.scale)) and np.isfinite(res.rmse)


def test_fit_weights_setting_is_honoured(tmp_path):
    from csgfit.exceptions import ConfigError
    from csgfit.fit import load_regressor
    from regpn.checkpoint import WEIGHTS_DIR

    shipped = load_regressor("default")
    by_path = load_regressor(str(WEIGHTS_DIR / "default.safetensors"))
    assert shipped is not None and by_path is not None and by_path is not shipped
    x = np.asarray(ss.sample_surface(TEMPLATES["rounded_box"], 512, seed=0), dtype=np.float32)
    assert np.array_equal(shipped.predict(x), by_path.predict(x))
    with pytest.raises(ConfigError, match="no_such_weights"):
        load_regressor("no_such_weights")
    with pytest.raises(ConfigError, match="missing.safetensors"):
        load_regressor(str(tmp_path / "missing.safetensors"))
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="bad.safetensors: not a regpn checkpoint") as info:
        load_regressor(str(bad))
    assert str(info.value).count("bad.safetensors") == 1 and "\n" not in str(info.value)


@pytest.mark.parametrize("kind", ["supershape", "box", "cylinder", "sphere"])
def test_refinement_jacobian_matches_differences_of_the_residuals(kind):
    """The refinement's Jacobian (exact derivatives chained through the parametrization) against central
    differences of the batched residual, for every kind's parametrization, at a pose away from the start."""
    from csgfit.fit.supershape_fit import Start, _batched_residual, _parametrize, _residual_and_jacobian

    rng = np.random.default_rng(3)
    P = rng.normal(size=(200, 3)) * [1.0, 0.7, 0.4] + 0.1
    shape = np.array([6, 3, 8, 8, 4, 20, 20, 20, 1, 1.0]) if kind == "supershape" else TEMPLATES[kind]
    start = Start(kind, np.array(shape, float), Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(),
                  np.array([0.05, -0.1, 0.02]), np.array([1.1, 0.8, 0.5]), "t")
    x0, _, _, unpack = _parametrize(start)
    x = x0 + 0.05 * rng.normal(size=len(x0))
    r, J = _residual_and_jacobian(P, unpack, x)
    np.testing.assert_array_equal(r, _batched_residual(P, *unpack(x[None]))[0])  # the same bits as fun's
    h = 1e-6 * np.maximum(1.0, np.abs(x))
    fd = ((_batched_residual(P, *unpack(x[None] + np.diag(h))) - _batched_residual(P, *unpack(x[None] - np.diag(h))))
          / (2 * h[:, None])).T
    assert J.shape == (len(P), len(x0))
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
