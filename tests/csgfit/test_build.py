"""csgfit.assemble.build and its parts: labelled samples, candidates, search, assembly, fallback."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit.assemble.build import BuildConfig, build_tree, chamfer_to_scan, hull_tree
from csgfit.assemble.candidates import dominant_frames, generate_candidates, inside_matrix, surfaces_from_segments
from csgfit.csg.evaluate import mesh_of
from csgfit.assemble.labels import base_epsilon, labelled_samples
from csgfit.assemble.search import (_search_component, apply_sequence, box_components, merge_samples, overlap_components,
                                    pack_columns, search)
from csgfit.synthetic.scenes import make_scene, scan_scene
from csgfit.segmentation import segment


@pytest.fixture(scope="module")
def plate():
    """Plate with one through-hole: scene, its segmentation and the labelled samples."""
    scene = make_scene("plate_holes", 0)
    pts, nrm = scan_scene(scene, 8000, seed=0)
    seg = segment(pts, nrm, seed=0)
    pre = seg.preprocessed
    samples = labelled_samples(seg.points, seg.normals, noise_sigma=pre.noise_sigma, spacing=pre.spacing, seed=0)
    return scene, seg, samples


def test_labels_agree_with_the_true_solid(plate):
    scene, _, s = plate
    truth = scene.tree.contains(s.points)
    surf = slice(0, s.n_surface)
    vol = slice(s.n_surface, None)
    assert np.mean(truth[surf] == s.inside[surf]) > 0.995
    assert np.mean(truth[vol] == s.inside[vol]) > 0.99
    assert s.inside[: s.n_surface // 2].sum() == 0 and s.inside[s.n_surface // 2: s.n_surface].all()


def test_epsilon_stays_under_half_a_thin_wall():
    # a 0.4 mm plate scanned densely with noise 0.05 mm: 3 sigma = 0.15 mm, half the wall = 0.2 mm
    rng = np.random.default_rng(0)
    n = 20000
    xy = rng.uniform(-20, 20, (n, 2))
    top = rng.random(n) < 0.5
    z = np.where(top, 0.2, -0.2) + rng.normal(0, 0.05, n)
    pts = np.c_[xy, z]
    nrm = np.zeros((n, 3))
    nrm[:, 2] = np.where(top, 1.0, -1.0)
    eps0 = base_epsilon(0.05, 0.3, np.linalg.norm([40, 40, 0.4]))
    s = labelled_samples(pts, nrm, noise_sigma=0.05, spacing=0.3, n_surface=4000, n_volume=0, seed=0)
    assert eps0 > 0.2  # the global offset would cross the wall ...
    assert np.median(s.eps) <= 0.45 * 0.4 + 1e-9  # ... the local one does not
    inside_true = np.abs(s.points[:, 2]) < 0.2
    assert np.mean(inside_true == s.inside) > 0.9


def test_candidates_contain_the_plate_and_the_hole(plate):
    scene, seg, _ = plate
    surf = surfaces_from_segments(seg.points, seg.normals, seg.segments)
    frames = dominant_frames(surf, seg.points)
    cands = generate_candidates(seg.points, surf, frames, tol=0.5)
    true_plate, true_hole = scene.tree.primitives()
    boxes = [c for c in cands if c.kind == "box" and c.role > 0]
    holes = [c for c in cands if c.kind == "cylinder" and c.role < 0]
    assert min(np.abs(c.translation - true_plate.translation).max() + np.abs(np.sort(c.scale) -
               np.sort(true_plate.scale)).max() for c in boxes) < 0.3
    best = min(holes, key=lambda c: np.linalg.norm(c.translation[:2] - true_hole.translation[:2]))
    assert best.scale[0] == pytest.approx(true_hole.scale[0], rel=0.02)
    # through-hole variant: longer than the plate is thick
    assert max(c.scale[2] for c in holes if np.linalg.norm(c.translation[:2] - best.translation[:2]) < 0.1) \
        > true_plate.scale[2]


def test_search_finds_solid_minus_cavity_even_when_the_solid_alone_scores_worse():
    # samples 0..99; solid A covers 0..79, cavities B (10..49) and C (40..69); truth = A \ (B u C)
    S = 100
    A, B, C, D = (np.zeros(S, bool) for _ in range(4))
    A[:80], B[10:50], C[40:70], D[90:] = True, True, True, True
    truth = A & ~B & ~C
    inside = np.stack([A, B, C, D])
    res = search(inside, truth, np.ones(S), np.array([1, -1, -1, 1]), penalty=0.5, beam=3)
    assert apply_sequence(inside, res.steps).tolist() == truth.tolist()
    assert res.steps[0] == ("union", 0) and {k for _, k in res.steps[1:]} == {1, 2}
    assert res.error == 0 and res.objective == pytest.approx(1.5)


def test_near_duplicates_of_a_better_first_move_do_not_crowd_the_answer_out_of_the_beam(monkeypatch):
    """The answer is solid X minus cavity Y (X alone scores worse than a slab A); A comes in six variants that
    differ by a hair. A beam of 2 holding two of them never reaches X; with a slot for a move unlike them, it
    does."""
    import csgfit.assemble.search as search_module

    S = 400
    truth = np.zeros(S, bool)
    truth[:100] = True
    X, Y = np.zeros(S, bool), np.zeros(S, bool)
    X[:250], Y[100:250] = True, True  # the part and a cavity around it; the cavity alone
    slabs = []
    for v in range(6):
        A = np.zeros(S, bool)
        A[:5], A[250:260], A[260 + v] = True, True, True
        slabs.append(A)
    inside = np.stack([X, Y, *slabs])
    weight = np.ones(S)
    weight[260:266] = 0.1  # where the variants differ: 0.05 % of the weight
    roles = np.array([1, -1] + [1] * 6)
    res = search(inside, truth, weight, roles, penalty=1.0, beam=2, split=False)
    assert res.steps == (("union", 0), ("difference", 1)) and res.error == 0
    monkeypatch.setattr(search_module, "DIVERSE_SLOTS", 0)
    monkeypatch.setattr(search_module, "MOVES_PER_ENTRY", 1)
    crowded = search(inside, truth, weight, roles, penalty=1.0, beam=2, split=False)
    assert crowded.error > 50  # the beam of slab variants alone: what the diverse slot prevents


def test_a_group_of_alternatives_gives_at_most_one_to_the_tree():
    """Two variants of one body (A covers 0..59, B 20..79; truth 0..79): their union is exact, but as
    alternatives only one may be used, and the search then adds the third candidate C (60..79)."""
    S = 100
    A, B, C = (np.zeros(S, bool) for _ in range(3))
    A[:60], B[20:80], C[60:80] = True, True, True
    truth = A | C
    inside = np.stack([A, B, C])
    free = search(inside, truth, np.ones(S), np.array([1, 1, 1]), penalty=0.5, beam=3)
    assert {k for _, k in free.steps} in ({0, 1}, {0, 2}) and free.error == 0
    grouped = search(inside, truth, np.ones(S), np.array([1, 1, 1]), penalty=0.5, beam=3,
                     groups=np.array([0, 0, -1]))
    used = {k for _, k in grouped.steps}
    assert not {0, 1} <= used and used == {0, 2} and grouped.error == 0


def test_merged_samples_give_the_same_search():
    """Samples with the same candidate bits and label merge into one of their summed weight; the search on the
    merged problem takes the same steps with the same error (integer weights: exact sums)."""
    rng = np.random.default_rng(3)
    K, regions = 12, 40
    region_bits = rng.random((K, regions)) < 0.3
    which = rng.integers(0, regions, 5000)  # 5,000 samples in 40 regions of equal candidate bits
    inside = region_bits[:, which]
    labels = rng.random(regions)[which] < 0.5
    labels[rng.random(5000) < 0.02] ^= True  # a few samples disagree with their region
    weight = rng.integers(1, 3, 5000).astype(float)
    sub, sub_labels, sub_weight = merge_samples(inside, labels, weight)
    assert sub.shape[1] <= 2 * regions and sub_weight.sum() == weight.sum()
    assert np.unique(np.vstack([sub, sub_labels[None]]), axis=1).shape[1] == sub.shape[1]  # no duplicates left
    roles = np.where(rng.random(K) < 0.7, 1, -1)
    merged = _search_component(sub, sub_labels, sub_weight, roles, 3.0, 3, 24, True)
    whole = _search_component(inside, labels, weight, roles, 3.0, 3, 24, True)
    assert merged == whole and merged[0]
    assert search(inside, labels, weight, roles, penalty=3.0).steps == tuple(whole[0])


def test_components_split_disjoint_candidates():
    inside = np.zeros((4, 10), bool)
    inside[0, :3] = inside[1, 2:5] = inside[2, 6:8] = inside[3, 8:] = True
    comps = overlap_components(inside)
    assert [c.tolist() for c in comps] == [[0, 1], [2], [3]]
    boxes = np.array([[[0, 0, 0], [1, 1, 1]], [[0.5, 0.5, 0.5], [2, 2, 2]], [[5, 5, 5], [6, 6, 6]]], float)
    assert [c.tolist() for c in box_components(boxes)] == [[0, 1], [2]]


def test_build_tree_plate_with_hole(plate):
    scene, seg, _ = plate
    pre = seg.preprocessed
    res = build_tree(seg.points, seg.normals, seg.segments, noise_sigma=pre.noise_sigma, spacing=pre.spacing)
    assert res.tree.n_primitives == 2
    assert res.tree.expression().startswith("difference(box")
    assert res.mesh.is_watertight and res.metrics["fallback"] is False
    assert res.metrics["cd_scan"] < 0.004
    inter = res.mesh.intersection(scene.mesh, engine="manifold").volume
    union = res.mesh.union(scene.mesh, engine="manifold").volume
    assert inter / union > 0.995
    again = build_tree(seg.points, seg.normals, seg.segments, noise_sigma=pre.noise_sigma, spacing=pre.spacing)
    assert again.tree == res.tree  # deterministic


def test_build_without_segments_still_gives_a_valid_solid():
    from csgfit.csg.primitives import Primitive

    sphere = Primitive.sphere((1.0, 2.0, 3.0), 5.0).to_trimesh(64, 32)
    pts, nrm = scan_scene(sphere, 3000, seed=0)
    res = build_tree(pts, nrm, (), config=BuildConfig(cd_trials=0))
    assert res.mesh.is_watertight and len(res.mesh.faces) > 0
    assert res.tree.n_primitives >= 1


def test_hull_fallback_contains_the_points():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * [3, 2, 1]
    tree = hull_tree(pts)
    mesh = mesh_of(tree)
    assert mesh.is_watertight
    assert np.mean(tree.contains(pts * 0.98)) > 0.99
    import trimesh

    hull = trimesh.convex.convex_hull(pts)
    assert mesh.volume == pytest.approx(hull.volume, rel=0.35)
    assert chamfer_to_scan(mesh, pts) < 0.1 * np.linalg.norm(pts.max(0) - pts.min(0))


@pytest.fixture(scope="module")
def plate_inside(plate):
    """The plate's candidates, frames, samples and inside matrix."""
    _, seg, samples = plate
    surf = surfaces_from_segments(seg.points, seg.normals, seg.segments)
    frames = dominant_frames(surf, seg.points)
    cands = generate_candidates(seg.points, surf, frames, tol=0.5)
    return cands, frames, samples, inside_matrix(cands, samples.points, frames)


def test_inside_matrix_matches_candidate_contains(plate_inside):
    cands, _, samples, M = plate_inside
    for k in range(0, len(cands), max(1, len(cands) // 7)):
        assert np.mean(M[k] == cands[k].contains(samples.points)) > 0.9999


def test_inside_matrix_box_ranges_equal_the_full_interval_tests(plate_inside):
    """The sorted-range shortcut gives exactly the closed-interval tests of every box on every sample."""
    cands, frames, samples, M = plate_inside
    boxes = [k for k, c in enumerate(cands) if c.kind == "box" and c.frame >= 0]
    assert len(boxes) >= 5
    for k in boxes:
        q = samples.points @ frames[cands[k].frame]
        full = np.all((q >= cands[k].lo) & (q <= cands[k].hi), axis=1)
        assert np.array_equal(M[k], full)


@pytest.mark.parametrize("order", ["C", "F"])
def test_pack_columns_equals_packbits_of_the_stacked_matrix(order):
    rng = np.random.default_rng(5)
    for K in (1, 7, 8, 9, 16, 23):
        inside = np.asarray(rng.random((K, 37)) < 0.4, order=order)
        last = rng.random(37) < 0.5
        want = np.packbits(np.vstack([inside, last[None]]), axis=0).T
        got = pack_columns(inside, last)
        assert got.flags["C_CONTIGUOUS"] and np.array_equal(got, want)


@pytest.mark.slow
def test_eight_boxes_in_eight_orientations_each_get_a_frame():
    """One frame per orientation, up to BuildConfig.max_frames (12): with 6 frames this part came back poor
    (coverage 0.82, cd 0.0120); measured with 12: coverage 0.964, cd 0.0027, 11 primitives, good."""
    import trimesh
    from scipy.spatial.transform import Rotation

    import csgfit
    from csgfit.csg.tree import CSGTree
    from csgfit.csg.primitives import Primitive

    rng = np.random.default_rng(3)
    boxes = [Primitive.box(((i % 4) * 30.0, (i // 4) * 30.0, 0.0), rng.uniform(10, 18, 3),
                           Rotation.random(random_state=100 + i).as_matrix()) for i in range(8)]
    mesh = CSGTree.union(*boxes).to_trimesh()
    pts, face = trimesh.sample.sample_surface(mesh, 24000, seed=1)
    fit = csgfit.fit_primitives(np.hstack([pts, mesh.face_normals[face]]), seed=0, threads=2)
    assert fit.metrics["verdict"] == "good"
    assert fit.metrics["coverage"] > 0.95 and fit.metrics["cd"] < 0.004


class _Unbuildable:
    """A candidate whose primitive's solid cannot be built: ``to_manifold`` raises ``error``."""

    def __init__(self, error):
        self.error = error
        self.primitive = self

    def to_manifold(self, *resolution):
        raise self.error


def test_a_tree_that_cannot_be_evaluated_is_warned_and_its_pruning_trial_skipped():
    """What evaluating a tree may raise (csgfit.assemble.build.EVALUATION_ERRORS): the quick Chamfer of the
    pruning trials is inf (the trial is not taken), with a FitWarning naming the cause; a bug propagates."""
    from csgfit.assemble.build import _quick_cd
    from csgfit.exceptions import CsgfitError, FitWarning
    from csgfit.notes import collecting_notes

    P = np.random.default_rng(0).random((50, 3))
    for error in (ValueError("manifold3d rejected the mesh: NotManifold"), CsgfitError("status NotManifold")):
        with collecting_notes() as notes, pytest.warns(FitWarning, match="pruning was not tried"):
            assert _quick_cd([("union", 0)], [_Unbuildable(error)], P, {}, 0) == float("inf")
        assert len(notes) == 1 and "NotManifold" in notes[0]
    with pytest.raises(AttributeError):
        _quick_cd([("union", 0)], [_Unbuildable(AttributeError("a bug of ours"))], P, {}, 0)


@pytest.mark.parametrize("seed,k,size", [(0, 1, 5.0), (1, 40, 3.0), (2, 700, 9.0), (3, 900, 40.0), (4, 600, 0.5)])
def test_box_components_equal_the_dense_overlap_graph(seed, k, size):
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    lo = rng.uniform(0, 100, (k, 3))
    boxes = np.stack([lo, lo + rng.uniform(0, size, (k, 3))], 1)
    boxes[::50, 1] += 60.0  # a few long boxes that reach across many others
    G = np.all((boxes[:, None, 0] <= boxes[None, :, 1]) & (boxes[None, :, 0] <= boxes[:, None, 1]), axis=2)
    n, lab = connected_components(csr_matrix(G), directed=False)
    dense = sorted([np.flatnonzero(lab == c) for c in range(n)], key=lambda g: int(g[0]))
    got = box_components(boxes, block=64)
    assert len(got) == len(dense) and all(np.array_equal(a, b) for a, b in zip(got, dense))
