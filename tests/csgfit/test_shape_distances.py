"""The batched surface distances of the RANSAC detector against their plain geometric definitions."""
import numpy as np
import pytest

from csgfit.segmentation.shapes import WIDTH, distances, distances_and_alignment


def _models(kind, rng, h=7):
    m = rng.normal(size=(h, WIDTH[kind]))
    if kind in ("plane", "cylinder"):
        m[:, :3] /= np.linalg.norm(m[:, :3], axis=1, keepdims=True)
    if kind == "cylinder":
        m[:, 6] = rng.uniform(0.2, 2.0, h)
    if kind == "sphere":
        m[:, 3] = rng.uniform(0.2, 2.0, h)
    if kind == "cone":
        m[:, 3:6] /= np.linalg.norm(m[:, 3:6], axis=1, keepdims=True)
        m[:, 6] = rng.uniform(0.1, 1.3, h)
    if kind != "plane":
        m[:, -1] = np.where(rng.random(h) < 0.5, -1.0, 1.0)
    return m


def _reference(kind, m, p, n):
    """Distance and signed normal cosine of one model, written out directly."""
    if kind == "plane":
        return np.abs(p @ m[:3] - m[3]), n @ m[:3]
    if kind == "sphere":
        v = p - m[:3]
        rho = np.linalg.norm(v, axis=1)
        return np.abs(rho - m[3]), m[4] * np.einsum("ij,ij->i", n, v) / rho
    axis, base = (m[:3], m[3:6]) if kind == "cylinder" else (m[3:6], m[:3])
    v = p - base
    t = v @ axis
    radial = v - t[:, None] * axis
    rho = np.linalg.norm(radial, axis=1)
    n_radial = np.einsum("ij,ij->i", n, radial) / rho
    if kind == "cylinder":
        return np.abs(rho - m[6]), m[7] * n_radial
    ca, sa = np.cos(m[6]), np.sin(m[6])
    on_sheet = t * ca + rho * sa >= 0
    dist = np.where(on_sheet, np.abs(rho * ca - t * sa), np.linalg.norm(v, axis=1))
    return dist, m[7] * (ca * n_radial - sa * (n @ axis))


@pytest.mark.parametrize("kind", ["plane", "cylinder", "sphere", "cone"])
def test_distances_match_geometry_and_each_other(kind):
    rng = np.random.default_rng(3)
    p = rng.normal(size=(300, 3)) * 2.0
    n = rng.normal(size=(300, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    m = _models(kind, rng)
    dist, align = distances_and_alignment(kind, m, p, n)
    assert dist.shape == align.shape == (len(m), len(p))
    for h in range(len(m)):
        ref_d, ref_a = _reference(kind, m[h], p, n)
        np.testing.assert_allclose(dist[h], ref_d, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(align[h], ref_a, rtol=1e-9, atol=1e-9)
        # one model at a time (the least-squares residual) gives the same bits as the batch row
        assert distances(kind, m[h], p)[0].tobytes() == distances_and_alignment(kind, m[h], p, n)[0][0].tobytes()
    assert distances(kind, m, p).tobytes() == dist.tobytes()
