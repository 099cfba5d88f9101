"""Assemble a CSG tree from detected surfaces and fitted primitives.

1. candidates: boxes, cylinders, spheres, cavities and the free clusters' fitted primitives
   (:mod:`csgfit.assemble.candidates`);
2. labelled samples with an adaptive offset (:mod:`csgfit.assemble.labels`) and the cached
   candidates x samples inside matrix;
3. beam search + pruning + reordering per overlap component (:mod:`csgfit.assemble.search`);
4. the tree is evaluated with manifold3d (:mod:`csgfit.csg.evaluate`); removing a primitive is accepted
   only when the Chamfer distance to the scan drops. The output is always a valid, non-empty manifold:
   when nothing else works the scan's convex hull (an intersection of half-space boxes) is returned and
   ``metrics["fallback"]`` says so.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from pipelines.schema import defaults
from regpn.threads import budget

from ..budget import current as current_budget
from ..csg.evaluate import is_solid
from ..exceptions import CsgfitError
from ..geometry import frame_from_axis, kdtree, raycasting_scene, sample_surface, surface_distance
from ..notes import error_cause, fit_warning
from .candidates import (Candidate, dominant_frames, generate_candidates,
                         inside_matrix, surfaces_from_segments)
from .holes import bore_joins, hole_wall, plane_holes
from .labels import labelled_samples
from .surfaces import CylinderSurface
from .search import prefix_states, suffix_maps, apply_sequence, search

__all__ = ["BuildConfig", "BuildResult", "build_tree", "tree_from_steps", "chamfer_to_scan", "hull_tree"]

_D = defaults("assemble", "beam_labelled")
#: What evaluating a tree of candidates raises when its solid cannot be built: ValueError (manifold3d rejected a
#: primitive's or a boolean's mesh, :func:`regpn.supershape.to_manifold`) and CsgfitError (manifold3d reported an
#: error status, :func:`csgfit.csg.evaluate.evaluate`). Anything else is a bug and propagates.
EVALUATION_ERRORS = (ValueError, CsgfitError)


@dataclass(frozen=True)
class BuildConfig:
    """Settings of the assembly: the pipeline's ``assemble`` keys (defaults: the schema's, stage
    ``beam_labelled`` for the keys only it has) and the builder's constants.

    size_penalty: objective cost per primitive as a fraction of the surface samples' total weight;
    min_gain: a search step is progress only when it gains more than this fraction of that weight;
    beam_width: partial trees kept per search step; max_primitives: most primitives; epsilon_frac: fixed
    sample offset as a fraction of the diagonal ("auto": adaptive); n_volume_samples: labelled volume
    samples; split_components: search each part of the candidates' overlap graph alone;
    mesh_resolution: the output section's grid; cd_trials: primitives tried for removal under the Chamfer
    check (0: off); cell_frames: frames that also get cell-decomposition boxes; plane_holes: round gaps in
    the faces become hole walls (:mod:`csgfit.assemble.holes`); join_bores: bores whose seen walls stop short
    of each other are joined through the unseen stretch (:func:`csgfit.assemble.holes.bore_joins`); snap, snap_angle_deg,
    snap_grid, snap_cost_frac: design intent after the build (:mod:`csgfit.assemble.snap`, applied by the stage).
    """

    epsilon_frac: float | str = _D["epsilon_frac"]
    n_volume_samples: int = _D["n_volume_samples"]
    max_primitives: int = _D["max_primitives"]
    size_penalty: float = _D["size_penalty"]
    min_gain: float = _D["min_gain"]
    beam_width: int = _D["beam_width"]
    split_components: bool = _D["split_components"]
    plane_holes: bool = _D["plane_holes"]
    join_bores: bool = _D["join_bores"]
    snap: bool = _D["snap"]
    snap_angle_deg: float = _D["snap_angle_deg"]
    snap_grid: float | str = _D["snap_grid"]
    snap_cost_frac: float = _D["snap_cost_frac"]
    mesh_resolution: tuple = tuple(defaults("output")["mesh_resolution"])
    # builder constants (not pipeline settings)
    intersection: bool = True
    n_surface: int = 12000
    # frames of box candidates: a part of many cuboids in as many orientations needs one per cuboid
    # (nine_cuboids has 15; with 6 its largest cuboid got no box: scan coverage 0.86 -> 0.99 with 12); parts
    # with at most 6 (34 of the 40 InverseCSG models) are unchanged
    max_frames: int = 12
    max_depths: int = 3
    cell_frames: int = 2
    cd_trials: int = 4
    cd_samples: int = 20000


@dataclass(frozen=True, eq=False)
class BuildResult:
    """tree (CSGTree), mesh (trimesh.Trimesh of the evaluated tree), metrics (dict), timings (dict)."""

    tree: object
    mesh: object
    metrics: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


def build_tree(points, normals, segments=(), *, free=(), noise_sigma: float = 0.0, spacing: float | None = None,
               config: BuildConfig | None = None, seed: int = 0) -> BuildResult:
    """Build the CSG tree of a scan.

    Parameters
    ----------
    points, normals : preprocessed scan points and unit outward normals.
    segments : the segmentation's ``Segment`` objects (plane / cylinder / sphere give candidates).
    free : sequence of ``(Primitive, FitStats | None, indices)`` fitted to free clusters; solid or cavity
        is decided from the normals of ``indices``.
    noise_sigma, spacing : estimated noise and point spacing (scan units).

    Shapes: points (N, 3), normals (N, 3) -> BuildResult
    """
    cfg = config or BuildConfig()
    t0 = time.perf_counter()
    timings: dict = {}
    P = np.asarray(points, float)
    Nn = np.asarray(normals, float)
    diag = float(np.linalg.norm(P.max(0) - P.min(0)))
    if spacing is None:
        spacing = float(np.median(cKDTree(P).query(P, k=2)[0][:, 1]))
    tol = max(2.5 * noise_sigma, 1.5 * spacing, 1e-3 * diag)

    surfaces, PL, NL, n_holes, n_joins = _surfaces_and_unseen_walls(P, Nn, segments, cfg, tol, spacing)
    frames = dominant_frames(surfaces, P, cfg.max_frames)
    free_c = [(prim, stats, _role_from_normals(prim, P[np.asarray(idx)], Nn[np.asarray(idx)]))
              for prim, stats, idx in free]
    cands = generate_candidates(P, surfaces, frames, tol=tol, free=free_c, max_depths=cfg.max_depths,
                                normals=NL, cell_frames=cfg.cell_frames, vote_points=PL)
    timings["candidates"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    samples = labelled_samples(PL, NL, noise_sigma=noise_sigma, spacing=spacing, n_surface=cfg.n_surface,
                               n_volume=cfg.n_volume_samples, seed=seed,
                               eps=None if cfg.epsilon_frac == "auto" else cfg.epsilon_frac * diag)
    inside = inside_matrix(cands, samples.points, frames)
    cands, inside = _unique_rows(cands, inside)
    timings["samples"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    res, penalty = _search_candidates(cands, inside, samples, cfg)
    timings["search"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    steps = list(res.steps)
    tree, mesh, cd, fallback = _checked_tree(steps, cands, P, inside, samples, penalty, cfg, seed)
    timings["check"] = time.perf_counter() - t3
    total_w = float(np.sum(samples.weight))
    label_err = float(np.sum(samples.weight[apply_sequence(inside, [s for s in steps]) != samples.inside])) \
        if steps and not fallback else float("nan")
    metrics = {
        "n_candidates": len(cands), "n_frames": len(frames), "n_components": res.components,
        "label_error": (label_err / total_w) if np.isfinite(label_err) else None,
        "cd_scan": cd / diag if diag > 0 else cd, "fallback": fallback,
        "n_prims": tree.n_primitives, "tol": tol, "eps": float(np.median(samples.eps)), "n_holes": n_holes,
        "n_bore_joins": n_joins,
    }
    timings["total"] = time.perf_counter() - t0
    return BuildResult(tree=tree, mesh=mesh, metrics=metrics, timings=timings)


def _surfaces_and_unseen_walls(P, Nn, segments, cfg: BuildConfig, tol: float, spacing: float):
    """The segments' surfaces with the walls the scanner did not see (holes in plane faces, the unseen stretches
    of bores, as the settings ask): (surfaces, the label points and normals, the scan's with those walls'
    appended, number of holes, number of bore joins)."""
    surfaces = surfaces_from_segments(P, Nn, segments)
    PL, NL = P, Nn  # the points the labels and cell votes see: the scan, and the hole walls it missed
    holes = plane_holes(P, Nn, surfaces.planes, tol=tol, cylinders=surfaces.cylinders) if cfg.plane_holes else []
    if holes:
        PL, NL, surfaces = _with_unseen_walls(PL, NL, surfaces, holes, [
            (h.axis, h.centre - 0.5 * h.depth * h.axis, h.radius, -0.5 * h.depth, 0.5 * h.depth) for h in holes])
    joins = bore_joins(P, Nn, surfaces.cylinders, tol=tol, spacing=spacing) if cfg.join_bores else []
    if joins:  # the unseen stretch's wall joins the labels; the joined bore is a cavity surface
        PL, NL, surfaces = _with_unseen_walls(PL, NL, surfaces, [j.wall for j in joins],
                                              [(j.axis, j.centre, j.radius, j.lo, j.hi) for j in joins])
    return surfaces, PL, NL, len(holes), len(joins)


def _search_candidates(cands, inside, samples, cfg: BuildConfig):
    """The tree search over the candidates' inside matrix (:func:`csgfit.assemble.search.search`): its result
    and the cost of a primitive (``size_penalty`` times the surface samples' weight)."""
    roles = np.array([c.role for c in cands], dtype=int)
    surface_weight = float(np.sum(samples.weight[:samples.n_surface]))
    penalty = cfg.size_penalty * surface_weight
    res = search(inside, samples.inside, samples.weight, roles, penalty=penalty, beam=cfg.beam_width,
                 max_steps=cfg.max_primitives, intersection=cfg.intersection, min_gain=cfg.min_gain * surface_weight,
                 boxes=np.array([c.aabb() for c in cands]) if cands else None, split=cfg.split_components,
                 groups=np.array([0 if getattr(c.primitive, "name", "") == "body" else -1 for c in cands], int),
                 stop=lambda: current_budget().expired("the assembly's tree search"))
    return res, penalty


def _with_unseen_walls(PL, NL, surfaces, walls, cylinders):
    """The label points and normals with the walls the scanner did not see (:func:`hole_wall` of each
    :class:`~csgfit.assemble.holes.PlaneHole` in ``walls``) appended, and ``surfaces`` with one cavity cylinder
    per wall (``cylinders``: its (axis, centre, radius, lo, hi)) whose points are that wall's."""
    pts = [hole_wall(w) for w in walls]
    start = np.cumsum([len(PL)] + [len(p[0]) for p in pts])
    PL, NL = np.concatenate([PL] + [p[0] for p in pts]), np.concatenate([NL] + [p[1] for p in pts])
    extra = tuple(CylinderSurface(*c, False, np.arange(start[i], start[i + 1])) for i, c in enumerate(cylinders))
    return PL, NL, replace(surfaces, cylinders=surfaces.cylinders + extra)


def tree_from_steps(steps, cands, points=None, diag: float | None = None, grow: float = 0.0, only=None):
    """A :class:`CSGTree` from a left-deep step sequence; runs of the same op share one node.

    Leaves carry FitStats when ``points`` is given (scan points near the leaf's surface). ``grow`` > 0
    scales the i-th primitive (of the steps in ``only``, default all) by ``1 + grow (1 + frac(0.618 i))``:
    distinct tiny growths that break exact coincidences.
    """
    from ..csg.tree import CSGTree

    def factor(i):
        return 1.0 + grow * (1.0 + (0.618034 * i) % 1.0) if (only is None or i in only) else 1.0

    # one k-d tree of the scan for every leaf's coverage (it was built again per leaf)
    kd = cKDTree(points) if points is not None and any(cands[k].fit is None for _, k in steps) else None
    leaves = [_leaf(cands[k], points, diag, factor(i), kd) for i, (_, k) in enumerate(steps)]
    tree = leaves[0]
    i = 1
    while i < len(steps):
        op = steps[i][0]
        j = i
        while j < len(steps) and steps[j][0] == op:
            j += 1
        group = leaves[i:j]
        tree = getattr(CSGTree, op)(tree, *group)
        i = j
    return tree


#: A surface sample counts in the surface -> scan half of :func:`chamfer_to_scan` given ``seen`` normals when its
#: outward normal is within this angle of some scan point's normal: a side that faces away from every observed
#: direction (the back of a part seen in one view, the underside of one seen from above) could not have been
#: scanned, and closing it is no error.
SEEN_ANGLE_DEG = 30.0
#: Scan normals kept for that test (every k-th point): plenty for the sphere of directions.
SEEN_NORMALS_MAX = 4096
#: ... and the share of them a direction needs within that angle to count as seen.
SEEN_MIN_SHARE = 0.005
#: Direction cells of the test (Fibonacci sphere; about 4.5 degrees apart).
SEEN_DIRECTIONS = 2000


def chamfer_to_scan(mesh, points, n: int = 20000, seed: int = 0, seen=None) -> float:
    """Symmetric mean distance between the scan and a mesh (scan units): scan -> mesh surface (exact,
    open3d raycasting) and area-uniform mesh samples -> nearest scan point, averaged.

    ``mesh``: a trimesh.Trimesh or a (vertices (V, 3), faces (F, 3)) pair. ``seen``: the scan's outward unit
    normals (N, 3) or None; given, the second half only averages the samples that face a direction the scan
    saw (:data:`SEEN_ANGLE_DEG`; all of them if none does). Shapes: points (N, 3) -> float
    """
    to_scan, to_surface, _ = scan_distances(mesh, points, n, seed, seen)
    return 0.5 * (to_scan + to_surface)


def scan_distances(mesh, points, n: int = 20000, seed: int = 0, seen=None, detail: bool = False):
    """The two halves of :func:`chamfer_to_scan` and the share of the surface facing a seen direction:
    (mean scan -> surface, mean surface samples -> scan, faced share; 1.0 without ``seen``). An empty mesh
    gives (inf, inf, 0.0). Shapes: points (N, 3) -> (float, float, float)

    ``detail``: a :class:`ScanDistances` instead, which adds the surface -> scan distances of the *exposed*
    seen-facing samples only: those whose outward normal ray leaves the solid without meeting it again. A bore's
    wall, a slot's sides or a pocket's walls look at the solid's own surface; the scanner may not have seen them
    for occlusion, so their distance from the scan is no evidence of extra material. A filled bore's cap or a
    wall carried past the scanned edge looks out into the open.
    """
    V, F = (mesh.vertices, mesh.faces) if hasattr(mesh, "faces") else mesh
    if len(F) == 0:
        return ScanDistances(float("inf"), float("inf"), 0.0, np.zeros(0)) if detail else \
            (float("inf"), float("inf"), 0.0)
    P = np.asarray(points, np.float32)
    d1 = surface_distance(mesh if hasattr(mesh, "faces") else (V, F), P)
    S, Sn, _ = sample_surface((V, F), n, seed)
    share = 1.0
    faced = np.ones(len(S), bool)
    if seen is not None:
        faced = facing_seen(Sn, seen)
        share = float(faced.mean())
        if not faced.any():
            faced[:] = True
    d2, _ = kdtree(P).query(S[faced], workers=budget())
    out = float(np.mean(d1)), float(np.mean(d2)), share
    if not detail:
        return out
    open_ = _exposed((V, F), S[faced], Sn[faced])
    return ScanDistances(*out, d2[open_])


@dataclass(frozen=True)
class ScanDistances:
    """:func:`scan_distances` in detail: the two mean halves (scan units), the faced share, and the surface ->
    scan distances of the exposed seen-facing samples (:func:`_exposed`)."""

    to_scan: float
    to_surface: float
    faced: float
    exposed: np.ndarray


def _exposed(mesh, samples, normals) -> np.ndarray:
    """Which surface samples look out into the open: the ray from just off the surface along the outward normal
    meets no face of the mesh. Shapes: samples (M, 3), normals (M, 3) -> (M,) bool"""
    import open3d as o3d

    V = np.asarray(mesh[0], float)
    if len(samples) == 0:
        return np.zeros(0, bool)
    eps = 1e-4 * float(np.linalg.norm(np.ptp(V, axis=0)))
    rays = np.hstack([samples + eps * normals, normals]).astype(np.float32)
    hits = raycasting_scene(mesh).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return ~np.isfinite(hits)


def facing_seen(normals, seen) -> np.ndarray:
    """Which of ``normals`` lie within :data:`SEEN_ANGLE_DEG` of directions the scan saw: directions with at least
    :data:`SEEN_MIN_SHARE` of the ``seen`` unit normals (at least 8) within that angle, so the scattered
    normals of stray points or of a few mis-oriented ones do not make every direction "seen".

    Shapes: normals (M, 3), seen (N, 3) -> (M,) bool
    """
    Q = np.asarray(seen, dtype=np.float64)
    Q = Q[np.all(np.isfinite(Q), axis=1)]
    Q = Q[::max(1, len(Q) // SEEN_NORMALS_MAX)]
    Q = Q / np.maximum(np.linalg.norm(Q, axis=1, keepdims=True), 1e-12)
    need = max(8, int(np.ceil(SEEN_MIN_SHARE * len(Q))))
    if len(Q) < need:
        return np.ones(len(normals), bool)
    tree, near = _direction_cells()
    count = np.bincount(tree.query(Q)[1], minlength=near.shape[1])  # scan normals per direction cell
    supported = near @ count >= need
    return supported[tree.query(np.asarray(normals, dtype=np.float64))[1]]


@functools.lru_cache(maxsize=1)
def _direction_cells():
    """The cells of :func:`facing_seen` (fixed by the module's constants, so built once): a k-d tree of the
    :data:`SEEN_DIRECTIONS` directions and the sparse 0/1 matrix of which cells lie within
    :data:`SEEN_ANGLE_DEG` of each other."""
    from scipy.sparse import csr_matrix

    dirs = _sphere_directions(SEEN_DIRECTIONS)
    tree = cKDTree(dirs)
    near = tree.query_ball_point(dirs, r=2.0 * np.sin(np.radians(SEEN_ANGLE_DEG) / 2.0))
    rows = np.repeat(np.arange(len(dirs)), [len(j) for j in near])
    cols = np.concatenate([np.asarray(j, dtype=np.int64) for j in near])
    return tree, csr_matrix((np.ones(len(cols), np.int64), (rows, cols)), shape=(len(dirs), len(dirs)))


def _sphere_directions(k: int) -> np.ndarray:
    """``k`` near-uniform unit vectors (Fibonacci sphere). Shapes: -> (k, 3)"""
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def hull_tree(points, max_planes: int = 32):
    """The scan's convex hull as an intersection of half-space boxes (the last-resort fallback).

    Hull facets are grouped by normal (at most ``max_planes`` directions); each group gives one slab
    ``n . x <= max over the group's vertices``, realised as a large box.
    """
    import trimesh

    from ..csg.primitives import Primitive
    from ..csg.tree import CSGTree

    P = np.asarray(points, float)
    hull = trimesh.convex.convex_hull(P)
    n = np.asarray(hull.face_normals)
    area = np.asarray(hull.area_faces)
    order = np.argsort(-area, kind="stable")
    dirs: list = []
    for i in order:
        if len(dirs) >= max_planes:
            break
        if all(float(n[i] @ d) < np.cos(np.radians(12)) for d in dirs):
            dirs.append(n[i])
    lo, hi = P.min(0), P.max(0)
    size = 4.0 * float(np.linalg.norm(hi - lo))
    centre = 0.5 * (lo + hi)
    boxes = []
    for d in dirs:
        off = float(np.max(P @ d))
        R = frame_from_axis(d)
        c = centre + (off - float(centre @ d) - size / 2) * d
        boxes.append(Primitive.box(c, [size, size, size], R))
    return CSGTree.intersection(*boxes)


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _checked_tree(steps, cands, P, inside, samples, penalty, cfg, seed):
    """Evaluate; drop borderline primitives when the scan Chamfer distance drops; fall back to the hull.

    Trials (removing a step whose label gain is below ``3 * penalty``) run on cached low-resolution
    manifolds of the candidates; the accepted tree is meshed once at full resolution.
    """
    from ..csg.evaluate import mesh_of

    diag = float(np.linalg.norm(P.max(0) - P.min(0)))
    if steps and cfg.cd_trials > 0 and len(steps) > 1 and not current_budget().expired("the tree check's pruning"):
        base_err = float(np.sum(samples.weight[apply_sequence(inside, steps) != samples.inside]))
        cost = []
        prefix, suffix = prefix_states(inside, steps), suffix_maps(inside, steps)  # a trial: one pass
        for i in range(1, len(steps)):
            f0, f1 = suffix[i + 1]
            err = float(np.sum(samples.weight[np.where(prefix[i], f1, f0) != samples.inside]))
            if err - base_err < 3.0 * penalty:
                cost.append((err, i))
        if cost:
            cache: dict = {}
            cd = _quick_cd(steps, cands, P, cache, seed)
            removed: set = set()
            for _, i in sorted(cost)[: cfg.cd_trials]:
                trial = [s for j, s in enumerate(steps) if j != i and j not in removed]
                cd2 = _quick_cd(trial, cands, P, cache, seed)
                if cd2 < cd * (1 - 1e-3):
                    cd = cd2
                    removed.add(i)
            steps[:] = [s for j, s in enumerate(steps) if j not in removed]
    if steps and steps[0][0] == "union":
        # exactly coincident faces / edges (snapped offsets) can leave distinct vertices at one position,
        # which any mesh reader merges into non-manifold edges: then grow the primitives through those
        # vertices by tiny, different factors and evaluate again (the last try grows every primitive)
        involved = None
        for grow in (0.0, 5e-4, 2e-3, 5e-3, 5e-3):
            try:
                tree = tree_from_steps(steps, cands, P, diag, grow=grow, only=involved)
                mesh = mesh_of(tree, n_theta=cfg.mesh_resolution[0], n_phi=cfg.mesh_resolution[1])
            except EVALUATION_ERRORS as exc:  # try the next growth, finally fall back: the fit says why
                fit_warning(f"evaluating the assembled tree failed ({error_cause(exc)}) with its primitives grown "
                            f"by {grow:g}; evaluated again grown further, else the convex hull stands in")
                involved = None
                continue
            if is_solid(mesh):
                return tree, mesh, chamfer_to_scan(mesh, P, cfg.cd_samples, seed), False
            hit = _coincident_primitives(tree, mesh, diag)
            involved = hit if hit and grow < 5e-3 else None
    tree = hull_tree(P)
    mesh = mesh_of(tree, n_theta=cfg.mesh_resolution[0], n_phi=cfg.mesh_resolution[1])
    return tree, mesh, chamfer_to_scan(mesh, P, cfg.cd_samples, seed), "convex_hull"


def _quick_cd(steps, cands, P, cache, seed, resolution=(64, 32)):
    """Scan Chamfer distance of a step sequence from cached low-resolution candidate manifolds."""
    if not steps or steps[0][0] != "union":
        return float("inf")
    try:
        solid = None
        for op, k in steps:
            if k not in cache:
                prim = cands[k].primitive if cands[k].primitive is not None else _to_prim(cands[k])
                cache[k] = prim.to_manifold(*resolution)
            m = cache[k]
            solid = m if solid is None else (solid + m if op == "union" else
                                             solid - m if op == "difference" else solid ^ m)
        m = solid.to_mesh()
        V = np.asarray(m.vert_properties, dtype=np.float64)[:, :3]
        F = np.asarray(m.tri_verts, dtype=np.int64).reshape(-1, 3)
    except EVALUATION_ERRORS as exc:  # the trial that needs this sequence is not taken: the fit says why
        fit_warning(f"a low-resolution evaluation of a pruned tree failed ({error_cause(exc)}); that pruning was "
                    f"not tried")
        return float("inf")
    return chamfer_to_scan((V, F), P, 10000, seed) if len(F) else float("inf")


def _to_prim(c):
    from ..fit import to_primitive

    return to_primitive(c.as_start())


def _unique_rows(cands, inside):
    """Drop candidates whose inside test equals an earlier one's on every sample (same role). A cavity
    keeps the largest such variant (it differs only where no sample lies: past the part, where a bigger
    cut is cleaner), a solid the first."""
    if not cands:
        return cands, inside
    keep: dict = {}
    packed = np.packbits(inside, axis=1)  # rows are contiguous: one pass, not one call a row
    for k, c in enumerate(cands):
        key = (c.role, packed[k].tobytes())
        j = keep.get(key)
        if j is None:
            keep[key] = k
        elif c.role < 0 and np.prod(c.scale) > np.prod(cands[j].scale):
            keep[key] = k
    idx = sorted(keep.values())
    if len(idx) == len(cands):
        return cands, inside
    return [cands[k] for k in idx], inside[idx]


def _coincident_primitives(tree, mesh, diag) -> set:
    """Pre-order indices of the primitives whose surface passes through vertices that coincide after
    merging (the cause of a non-manifold merged mesh)."""
    v = np.round(np.asarray(mesh.vertices), 8)
    uniq, counts = np.unique(v, axis=0, return_counts=True)
    dup = uniq[counts > 1]
    if len(dup) == 0:
        return set()
    return {i for i, prim in enumerate(tree.primitives())
            if np.any(np.abs(prim.surface_distance_approx(dup)) < 1e-6 * diag)}


def _leaf(c: Candidate, points, diag, factor: float = 1.0, kd=None):
    from ..csg.primitives import Primitive
    from ..csg.tree import CSGTree

    prim = c.primitive if c.primitive is not None else _to_prim(c)
    if factor != 1.0:
        prim = Primitive(prim.shape, prim.translation, prim.rotation, prim.scale * factor, prim.kind, prim.name)
    stats = c.fit if c.fit is not None else (_leaf_stats(prim, points, diag, kd) if points is not None else None)
    return CSGTree.leaf(prim, stats)


def _leaf_stats(prim, points, diag, kd=None):
    """FitStats of a leaf: scan points within 1 % of the diagonal of its surface, their rms distance, and the
    share of its mesh vertices within that of a scan point (``kd``: a cKDTree of ``points``, else built here)."""
    from ..csg.tree import FitStats

    tol = 0.01 * diag
    d = prim.surface_distance_approx(points)
    near = np.abs(d) <= tol
    rmse = float(np.sqrt(np.mean(d[near] ** 2))) if near.any() else 0.0
    verts, _ = prim.to_mesh(32, 16)
    dist, _ = (kd if kd is not None else cKDTree(points)).query(verts, workers=budget())
    coverage = float(np.mean(dist <= tol))
    return FitStats(points=int(near.sum()), rmse=rmse, coverage=coverage)


def _role_from_normals(prim, pts, nrm) -> int:
    """+1 (solid) when the cluster's normals point away from the primitive's centre, else -1 (cavity)."""
    if len(pts) == 0:
        return 1
    d = pts - np.asarray(prim.translation, float)
    return 1 if float(np.mean(np.einsum("ij,ij->i", d, nrm))) >= 0 else -1
