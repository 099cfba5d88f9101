"""csgfit.fit.normalize: PCA frame, normalize / denormalize, farthest point resampling."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from csgfit.fit.normalize import denormalize, farthest_point_indices, normalize_cluster, pca_frame, resample


def _box_cloud(half=(3.0, 2.0, 0.5), k=24):
    """Points on a regular grid over the surface of an axis-aligned box (exactly symmetric)."""
    half = np.asarray(half, float)
    t = (np.arange(k) + 0.5) / k * 2 - 1
    u, v = np.meshgrid(t, t)
    faces = []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        for sign in (-1.0, 1.0):
            f = np.zeros((u.size, 3))
            f[:, axis] = sign * half[axis]
            f[:, a], f[:, b] = u.ravel() * half[a], v.ravel() * half[b]
            faces.append(f)
    return np.concatenate(faces)


def test_pca_frame_is_right_handed_sorted_and_deterministic():
    p = _box_cloud()
    R = pca_frame(p)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    var = np.var(p @ R, axis=0)
    assert var[0] >= var[1] >= var[2]
    assert np.array_equal(R, pca_frame(p.copy()))
    # the principal axes of an axis-aligned 3 x 2 x 0.5 box are the coordinate axes
    assert np.allclose(np.abs(R), np.eye(3), atol=1e-9)


def test_pca_frame_signs_follow_the_skewed_side():
    rng = np.random.default_rng(1)
    p = np.c_[rng.exponential(2.0, 4000), rng.normal(0, 0.5, 4000) ** 3, rng.normal(0, 0.1, 4000)]
    R = pca_frame(p)
    assert R[0, 0] > 0.99  # heavy tail on +x
    rot = Rotation.from_rotvec([0.3, -0.4, 0.2]).as_matrix()
    R2 = pca_frame(p @ rot.T)
    assert np.allclose(R2, rot @ R, atol=1e-6)  # equivariant: same frame carried by the rotation


@pytest.mark.parametrize("isotropic", [False, True])
def test_normalize_round_trip_and_extents(isotropic):
    rot = Rotation.from_rotvec([0.5, 0.2, -0.7]).as_matrix()
    p = _box_cloud() @ rot.T + [10.0, -4.0, 2.0]
    norm = normalize_cluster(p, isotropic=isotropic)
    assert np.allclose(norm.scale, [3.0, 2.0, 0.5], rtol=1e-6)
    assert np.allclose(norm.centre, [10.0, -4.0, 2.0], atol=1e-6)
    q = norm.points_local
    if isotropic:
        assert np.abs(q).max() == pytest.approx(1.0)
        assert np.allclose(q.max(0) - q.min(0), 2 * norm.scale / norm.scale.max(), rtol=1e-3)
    else:
        assert np.allclose(q.max(0), 1.0) and np.allclose(q.min(0), -1.0)
    assert np.allclose(denormalize(q, norm), p, atol=1e-9)
    assert np.allclose(norm.to_local(p), q, atol=1e-12)
    assert norm.isotropic == isotropic


def test_normals_stay_normal_under_anisotropic_scaling():
    p = _box_cloud()
    half = np.array([3.0, 2.0, 0.5])
    k = np.argmax(np.abs(p) / half, axis=1)
    nrm = np.zeros_like(p)
    nrm[np.arange(len(p)), k] = np.sign(p[np.arange(len(p)), k])
    norm = normalize_cluster(p, nrm)
    nl = norm.normals_local
    assert np.allclose(np.linalg.norm(nl, axis=1), 1.0)
    # in the unit cube frame each normal is still a coordinate axis (up to sign)
    assert np.allclose(np.abs(nl).max(1), 1.0, atol=1e-9)


def test_resample_counts_subset_and_seed():
    p = np.random.default_rng(0).normal(size=(5000, 3))
    a, ia = resample(p, 512, seed=3, return_index=True)
    assert a.shape == (512, 3) and len(np.unique(ia)) == 512
    assert np.array_equal(a, p[ia])
    assert np.array_equal(a, resample(p, 512, seed=3))
    assert not np.array_equal(a, resample(p, 512, seed=4))


def test_resample_spreads_points_better_than_random():
    p = np.random.default_rng(0).uniform(-1, 1, (4000, 3))
    fps = resample(p, 256, seed=0)
    rnd = p[np.random.default_rng(0).choice(len(p), 256, replace=False)]
    nn = lambda x: cKDTree(x).query(x, k=2)[0][:, 1].min()  # noqa: E731
    assert nn(fps) > 3 * nn(rnd)


def test_resample_pads_small_sets_by_seeded_repetition():
    p = np.arange(30, dtype=float).reshape(10, 3)
    out, idx = resample(p, 25, seed=1, return_index=True)
    assert out.shape == (25, 3)
    assert np.array_equal(idx[:10], np.arange(10))
    assert np.array_equal(idx, resample(p, 25, seed=1, return_index=True)[1])
    with pytest.raises(ValueError):
        resample(np.zeros((0, 3)), 4)


def test_farthest_point_indices_picks_extremes_first():
    p = np.array([[0, 0, 0], [10, 0, 0], [5, 0, 0], [1, 0, 0]], float)
    assert list(farthest_point_indices(p, 3, start=0)) == [0, 1, 2]
