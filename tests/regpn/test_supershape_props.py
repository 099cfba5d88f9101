"""Geometric properties of regpn.supershape: meshes, sampling, gradients, batching, errors."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from regpn import supershape as ss
from regpn.params import TEMPLATES, ParameterError, SupershapeParams, get_preset

SPHERE = TEMPLATES["sphere"]
CUBE = np.array([4, 100, 100, 100, 4, 100, 100, 100, 1, 1], float)


@pytest.mark.parametrize("preset", ["paper", "wide", "industrial"])
def test_mesh_watertight_and_manifold_for_random_params(preset):
    import manifold3d

    params, _ = get_preset(preset).sample(200, np.random.default_rng(123))
    for p in params:
        v, f = ss.mesh(p, 64, 32)
        assert np.all(np.isfinite(v))
        m = ss.to_manifold(v, f)
        assert m.status() == manifold3d.Error.NoError and not m.is_empty()
        assert m.volume() > 0  # outward orientation
    # one full-resolution check with trimesh: closed, consistently wound, one body
    tm = ss.to_trimesh(*ss.mesh(params[0]))
    assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0


def test_mesh_seam_and_poles_closed():
    v, f = ss.mesh(SPHERE, 16, 8)
    assert v.shape == (16 * 7 + 2, 3) and f.shape == (2 * 16 * 7, 3)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # every edge shared by exactly two faces: no seam, no open pole
    np.testing.assert_allclose(v[-2:], [[0, 0, -1], [0, 0, 1]], atol=1e-15)


def test_mesh_volume_converges_to_exact_volume():
    for p in (SPHERE, CUBE, np.array([6, 30, 40, 50, 3, 20, 60, 25, 1, 1.0])):
        vol = ss.to_manifold(*ss.mesh(p, 256, 128)).volume()
        assert vol == pytest.approx(ss.volume(p), rel=3e-3)


def test_cube_corners_on_mesh_vertices():
    v, _ = ss.mesh(CUBE, 128, 64)
    # θ count divisible by 8 and φ by 4: the diagonal directions are grid vertices (corner pulled in by 3^(-1/n))
    assert np.max(np.abs(v)) == pytest.approx(1.0, abs=2e-2)
    assert np.max(np.linalg.norm(v, axis=1)) == pytest.approx(np.sqrt(3) * 3 ** (-1 / 100), rel=1e-3)


@pytest.mark.parametrize("p", [SPHERE, CUBE, np.array([7, 20, 45, 80, 2, 60, 30, 90, 1, 1.0])])
def test_samples_on_surface(p):
    pts, nrm = ss.sample_surface(p, 2000, seed=3, return_normals=True)
    assert pts.shape == (2000, 3) and nrm.shape == (2000, 3)
    assert np.max(np.abs(ss.inside_outside(pts, p))) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
    # outward normals: a point pushed along its normal goes outside
    assert np.mean(ss.inside_outside(pts + 1e-3 * nrm, p) < 0) > 0.98


def test_sample_surface_area_uniform_on_sphere():
    """z of area-uniform points on a sphere is uniform on [-1, 1] (Archimedes).

    Naive uniform (θ, φ) sampling puts 29 % of the points at |z| > 0.9 instead of 10 %; the test fails for it.
    """
    z = ss.sample_surface(SPHERE, 20000, seed=0)[:, 2]
    frac = np.mean(np.abs(z) > 0.9)
    assert frac == pytest.approx(0.10, abs=0.012)
    hist, _ = np.histogram(z, bins=10, range=(-1, 1))
    assert hist.min() / hist.max() > 0.9
    rng = np.random.default_rng(0)
    naive = ss.surface_points(rng.uniform(-np.pi, np.pi, 20000), rng.uniform(-np.pi / 2, np.pi / 2, 20000), SPHERE)
    assert np.mean(np.abs(naive[:, 2]) > 0.9) > 0.2


def test_sample_surface_area_uniform_on_cube_faces():
    pts = ss.sample_surface(CUBE, 12000, seed=1)
    face = np.argmax(np.abs(pts), axis=1) * 2 + (np.take_along_axis(pts, np.argmax(np.abs(pts), 1)[:, None], 1)[:, 0] > 0)
    counts = np.bincount(face, minlength=6)
    assert counts.min() / counts.max() > 0.9


def test_sample_surface_seeded():
    a = ss.sample_surface(CUBE, 100, seed=5)
    b = ss.sample_surface(CUBE, 100, seed=5)
    c = ss.sample_surface(CUBE, 100, seed=6)
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_inside_outside_signs():
    p = np.array([5, 30, 40, 50, 3, 20, 60, 25, 1, 1.0])
    pts = ss.sample_surface(p, 500, seed=0)
    assert np.all(ss.inside_outside(0.9 * pts, p) > 0)
    assert np.all(ss.inside_outside(1.1 * pts, p) < 0)
    np.testing.assert_allclose(ss.radial_distance(0.9 * pts, p), 0.1 * np.linalg.norm(pts, axis=1), rtol=1e-9)


def test_torch_gradients_finite_and_correct():
    p = torch.tensor([5.0, 30, 40, 50, 3, 20, 60, 25, 1, 1], dtype=torch.float64, requires_grad=True)
    P = torch.tensor(ss.sample_surface(p.detach().numpy(), 256, seed=0) * 1.05, requires_grad=True)
    d = ss.radial_distance(P, p).pow(2).mean()
    d.backward()
    assert torch.isfinite(p.grad).all() and torch.isfinite(P.grad).all()
    # finite-difference check of d/dn2
    g = p.grad[2].item()
    h = 1e-5
    q = p.detach().clone(); q[2] += h
    dp = ss.radial_distance(P.detach(), q).pow(2).mean().item()
    q[2] -= 2 * h
    dm = ss.radial_distance(P.detach(), q).pow(2).mean().item()
    assert g == pytest.approx((dp - dm) / (2 * h), rel=1e-5)
    # poles and the origin axis: gradient finite
    Z = torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, -2.0]], dtype=torch.float64)
    ss.radial_distance(Z, p).sum().backward()
    assert torch.isfinite(p.grad).all()


def test_torch_float32_batched():
    params = torch.tensor(get_preset("paper").sample(4, np.random.default_rng(0))[0], dtype=torch.float32)
    pts = torch.randn(4, 100, 3)
    F = ss.inside_outside(pts, params[:, None, :])
    assert F.shape == (4, 100) and F.dtype == torch.float32 and torch.isfinite(F).all()
    F64 = ss.inside_outside(pts.double().numpy(), params[:, None, :].double().numpy())
    np.testing.assert_allclose(F.numpy(), F64, rtol=1e-4, atol=1e-4)


def test_batched_surface_points_and_volume():
    params = get_preset("paper").sample(3, np.random.default_rng(1))[0]
    th = np.linspace(-3, 3, 7)
    X = ss.surface_points(th[None, :], np.zeros((3, 7)), params[:, None, :])
    assert X.shape == (3, 7, 3)
    for i in range(3):
        np.testing.assert_allclose(X[i], ss.surface_points(th, 0.0, params[i]))
    V = ss.volume(params)
    assert V.shape == (3,) and V[1] == pytest.approx(ss.volume(params[1]))


def test_overflow_free_for_exponent_1000():
    p = np.array([4, 1000, 1000, 1000, 4, 1000, 1000, 1000, 1, 1.0])
    v, f = ss.mesh(p)
    assert np.all(np.isfinite(v)) and np.max(np.abs(v)) <= 1.0 + 1e-9
    assert ss.volume(p) == pytest.approx(7.99996, rel=1e-5)


@pytest.mark.parametrize("bad", [
    [4, 0, 2, 2, 4, 2, 2, 2, 1, 1], [4, 2, -1, 2, 4, 2, 2, 2, 1, 1], [4, 2, 2, 2, 4, 2, 2, 2, 0, 1],
    [4, 2, 2, np.nan, 4, 2, 2, 2, 1, 1], [-1, 2, 2, 2, 4, 2, 2, 2, 1, 1], [4, 2, 2],
])
def test_impossible_parameters_rejected(bad):
    with pytest.raises(ParameterError) as e:
        ss.mesh(np.array(bad, float))
    assert "\n" not in str(e.value)


def test_params_dataclass_roundtrip():
    sp = SupershapeParams.from_array(CUBE)
    assert np.array_equal(sp.as_array(), CUBE)
    assert SupershapeParams.from_dict(sp.as_dict()) == sp
    np.testing.assert_allclose(ss.sample_surface(sp, 10, 0), ss.sample_surface(CUBE, 10, 0))
    with pytest.raises(ParameterError):
        SupershapeParams(4, -2, 2, 2, 4, 2, 2, 2)


def test_surface_radius_grad_matches_central_differences():
    """The exact derivatives of R(P) (the fits' Jacobian) against central differences, on shapes whose radius
    stays moderate (where differences are accurate): every parameter but m and M, and the three coordinates;
    R itself is surface_radius's array."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        ex = np.exp(rng.uniform(np.log(1.2), np.log(60.0), 6))
        ex[0], ex[3] = rng.uniform(1.0, 8.0, 2)  # n1, N1: radius within ~2^(n2 / 2 n1)
        par = np.array([rng.integers(1, 13), *ex[:3], rng.integers(1, 5), *ex[3:], *rng.uniform(0.7, 1.3, 2)])
        P = rng.normal(size=(64, 3)) * rng.uniform(0.3, 2.0, 3)
        R, grad, dpar = ss.surface_radius_grad(P, par)
        assert np.array_equal(R, ss.surface_radius(P, par))
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-6
            fd = (ss.surface_radius(P + e, par) - ss.surface_radius(P - e, par)) / 2e-6
            np.testing.assert_allclose(grad[:, k], fd, rtol=1e-4, atol=1e-5 * float(R.max()))
        for k in (1, 2, 3, 5, 6, 7, 8, 9):
            e = np.zeros(10)
            e[k] = 1e-6 * par[k]
            fd = (ss.surface_radius(P, par + e) - ss.surface_radius(P, par - e)) / (2 * e[k])
            np.testing.assert_allclose(dpar[:, k], fd, rtol=1e-4, atol=1e-5 * float(R.max()))


def test_surface_radius_grad_on_the_axis_and_at_term_zeros():
    """On the z axis and where cos / sin of m t / 4 vanish (a cube's faces) the derivatives stay finite."""
    P = np.array([[0.0, 0.0, 0.7], [0.0, 0.0, -0.3], [0.5, 0.0, 0.0], [0.0, 0.5, 0.1], [0.3, 0.3, 0.0]])
    R, grad, dpar = ss.surface_radius_grad(P, CUBE)
    assert np.all(np.isfinite(grad)) and np.all(np.isfinite(dpar))
    np.testing.assert_allclose(R, ss.surface_radius(P, CUBE))
    # on the axis of a sphere R = 1 everywhere: no gradient
    _, g, _ = ss.surface_radius_grad(P, SPHERE)
    np.testing.assert_allclose(g, 0.0, atol=1e-12)
