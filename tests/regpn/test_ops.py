"""regpn.ops against brute-force numpy references."""
import numpy as np
import pytest
import torch

from regpn.ops import ball_query, farthest_point_sample, group, index_points, knn, square_distance

torch.set_num_threads(1)


def _cloud(B=3, N=200, seed=0, dtype=torch.float64):
    rng = np.random.default_rng(seed)
    return torch.as_tensor(rng.normal(size=(B, N, 3)), dtype=dtype)


def fps_numpy(xyz: np.ndarray, npoint: int, start: int = 0) -> np.ndarray:
    """Textbook FPS on one cloud: argmax over min distance to the picked set."""
    picks = [start]
    for _ in range(npoint - 1):
        d = ((xyz[:, None, :] - xyz[None, picks, :]) ** 2).sum(-1).min(1)
        picks.append(int(np.argmax(d)))
    return np.array(picks)


def ball_query_numpy(radius, nsample, xyz, new_xyz):
    out = np.empty((len(new_xyz), nsample), dtype=np.int64)
    for s, c in enumerate(new_xyz):
        inside = [j for j in range(len(xyz)) if ((xyz[j] - c) ** 2).sum() < radius**2]
        if not inside:
            inside = [int(np.argmin(((xyz - c) ** 2).sum(-1)))]
        found = inside[:nsample]
        out[s] = found + [found[0]] * (nsample - len(found))
    return out


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fps_matches_brute_force(dtype):
    xyz = _cloud(B=3, N=150, seed=1, dtype=dtype)
    idx = farthest_point_sample(xyz, 40)
    assert idx.shape == (3, 40) and idx.dtype == torch.long
    for b in range(3):
        np.testing.assert_array_equal(idx[b].numpy(), fps_numpy(xyz[b].numpy(), 40))


def test_fps_start_and_determinism():
    xyz = _cloud(B=2, N=100, seed=2)
    start = torch.tensor([5, 17])
    idx = farthest_point_sample(xyz, 20, start=start)
    for b in range(2):
        np.testing.assert_array_equal(idx[b].numpy(), fps_numpy(xyz[b].numpy(), 20, int(start[b])))
    assert torch.equal(farthest_point_sample(xyz, 20), farthest_point_sample(xyz, 20))
    assert torch.equal(farthest_point_sample(xyz, 20, start=3)[:, 0], torch.tensor([3, 3]))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fps_numpy_loop_equals_torch_loop(dtype):
    """CPU tensors take the numpy loop; other devices the torch loop: the same picks (the same arithmetic)."""
    from regpn.ops.sampling import _fps

    xyz = _cloud(B=32, N=512, seed=7, dtype=dtype)
    for start in (None, 11, torch.arange(32) * 3):
        assert torch.equal(farthest_point_sample(xyz, 128, start=start), _fps(xyz, 128, start))


def test_fps_spreads_points():
    """Unique picks, and the picked set's min pairwise distance beats random subsets (and is
    at least the covering radius of the picks, the FPS guarantee)."""
    xyz = _cloud(B=1, N=400, seed=3)
    idx = farthest_point_sample(xyz, 32)[0]
    assert len(set(idx.tolist())) == 32
    pick = xyz[0, idx]
    d = torch.cdist(pick, pick) + torch.eye(32, dtype=xyz.dtype) * 1e9
    min_pair = d.min().item()
    covering = torch.cdist(xyz[0], pick).min(1).values.max().item()
    assert min_pair >= covering - 1e-12
    rng = np.random.default_rng(0)
    rand_min = []
    for _ in range(20):
        r = xyz[0, rng.choice(400, 32, replace=False)]
        rand_min.append((torch.cdist(r, r) + torch.eye(32, dtype=xyz.dtype) * 1e9).min().item())
    assert min_pair > 2.0 * np.median(rand_min)


def test_fps_bad_input():
    with pytest.raises(ValueError):
        farthest_point_sample(torch.zeros(2, 10, 2), 3)
    with pytest.raises(ValueError):
        farthest_point_sample(torch.zeros(2, 10, 3), 11)


@pytest.mark.parametrize("radius,nsample", [(0.6, 8), (1.0, 16), (3.0, 32), (0.05, 4)])
def test_ball_query_matches_brute_force(radius, nsample):
    xyz = _cloud(B=2, N=120, seed=4)
    new_xyz = index_points(xyz, farthest_point_sample(xyz, 25))
    idx = ball_query(radius, nsample, xyz, new_xyz)
    assert idx.shape == (2, 25, nsample)
    for b in range(2):
        ref = ball_query_numpy(radius, nsample, xyz[b].numpy(), new_xyz[b].numpy())
        np.testing.assert_array_equal(idx[b].numpy(), ref)


def test_ball_query_float32_and_empty_ball():
    xyz = _cloud(B=2, N=64, seed=5, dtype=torch.float32)
    centres = torch.cat([xyz[:, :3], torch.full((2, 1, 3), 50.0)], dim=1)  # last centre: empty ball
    idx = ball_query(0.8, 70, xyz, centres)  # nsample > N pads too
    for b in range(2):
        ref = ball_query_numpy(0.8, 70, xyz[b].double().numpy(), centres[b].double().numpy())
        np.testing.assert_array_equal(idx[b].numpy(), ref)
    assert torch.equal(ball_query(0.8, 70, xyz, centres), idx)


def test_knn_matches_brute_force():
    xyz = _cloud(B=2, N=90, seed=6)
    new_xyz = xyz[:, :10]
    idx = knn(7, xyz, new_xyz)
    assert idx.shape == (2, 10, 7)
    for b in range(2):
        d = ((new_xyz[b].numpy()[:, None] - xyz[b].numpy()[None]) ** 2).sum(-1)
        np.testing.assert_array_equal(idx[b].numpy(), np.argsort(d, axis=1, kind="stable")[:, :7])
    np.testing.assert_array_equal(idx[:, :, 0].numpy(), np.tile(np.arange(10), (2, 1)))


def test_square_distance_exact():
    a, b = _cloud(2, 7, seed=7), _cloud(2, 11, seed=8)
    ref = ((a.numpy()[:, :, None] - b.numpy()[:, None]) ** 2).sum(-1)
    np.testing.assert_allclose(square_distance(a, b).numpy(), ref, rtol=0, atol=1e-13)


def test_index_points_and_group():
    xyz = _cloud(B=2, N=30, seed=9).requires_grad_(True)
    feats = torch.arange(2 * 30 * 4, dtype=torch.float64).view(2, 30, 4)
    idx = torch.randint(0, 30, (2, 5, 6), generator=torch.Generator().manual_seed(0))
    got = index_points(feats, idx)
    assert got.shape == (2, 5, 6, 4)
    for b in range(2):
        np.testing.assert_array_equal(got[b].numpy(), feats[b].numpy()[idx[b].numpy()])
    assert index_points(feats, idx[:, :, 0]).shape == (2, 5, 4)
    centres = xyz[:, :5]
    g = group(xyz, centres, idx, feats, scale=torch.tensor([2.0, 4.0], dtype=torch.float64))
    assert g.shape == (2, 5, 6, 7)
    for b, s in ((0, 2.0), (1, 4.0)):
        rel = (xyz[b].detach().numpy()[idx[b].numpy()] - centres[b].detach().numpy()[:, None]) / s
        np.testing.assert_allclose(g[b, ..., :3].detach().numpy(), rel, atol=1e-12)
        np.testing.assert_array_equal(g[b, ..., 3:].detach().numpy(), feats[b].numpy()[idx[b].numpy()])
    assert group(xyz, centres, idx).shape == (2, 5, 6, 3)
    g.sum().backward()
    assert torch.isfinite(xyz.grad).all()


def test_queries_restore_thread_count():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        xyz = _cloud(B=2, N=50, seed=10, dtype=torch.float32)
        farthest_point_sample(xyz, 8)
        ball_query(0.5, 4, xyz, xyz[:, :8])
        knn(4, xyz, xyz[:, :8])
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_thread_budget_follows_the_innermost_limit():
    """regpn.threads.budget: 1 outside any thread_limit, the innermost count inside, restored on the way out
    (also in a worker thread, which starts outside any)."""
    from concurrent.futures import ThreadPoolExecutor

    from regpn.threads import budget, thread_limit

    assert budget() == 1
    with thread_limit(2, blas=False, openmp=False, torch=False):
        assert budget() == 2
        with thread_limit(1, blas=False, openmp=False, torch=False):
            assert budget() == 1
        assert budget() == 2
        with ThreadPoolExecutor(1) as pool:
            assert pool.submit(budget).result() == 1
    assert budget() == 1
