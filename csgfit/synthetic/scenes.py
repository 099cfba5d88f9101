"""Seeded synthetic industrial parts (CSG trees of posed supershapes) and simulated scans of them.

Nine templates (:data:`SCENE_KINDS`), each a random part in millimetres built from 1-8
primitives with union, difference and intersection: a box, a plate with holes, a flange, an L
bracket, a shaft with a collar, a pipe tee, a block with a pocket, a rounded block and a sphere on a
box. :func:`make_scene` builds one, :func:`scan_scene` samples a point cloud from it (noise,
outliers, partial views, non-uniform density) and :func:`write_scenes` writes a benchmark folder
with the ground truth. The virtual scanner (:func:`virtual_scan`, scanner-like clouds: views, occlusion,
grazing losses, range noise, registration error, stray points) lives in :mod:`csgfit.synthetic.scanner` and is
re-exported here.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..csg.evaluate import mesh_of
from ..csg.tree import CSGTree
from ..exceptions import OutputError, ParameterError
from ..geometry import raycasting_scene
from ..csg.primitives import Primitive
from .scanner import SCANNER_PRESETS, ScannerConfig, VirtualScan, part_pose, scanner_preset, virtual_scan

__all__ = ["Scene", "SCENE_KINDS", "SCENE_PRIMITIVES", "make_scene", "random_scene", "scan_scene",
           "write_scene", "write_scenes", "posed_tree", "ScannerConfig", "VirtualScan", "SCANNER_PRESETS",
           "scanner_preset", "part_pose", "virtual_scan"]

_Z = (0.0, 0.0, 1.0)
_X = (1.0, 0.0, 0.0)
_Y = (0.0, 1.0, 0.0)


@dataclass(frozen=True)
class Scene:
    """A synthetic part: ``name`` (``<kind>_s<seed>``), ground-truth ``tree`` and its ``mesh`` (trimesh)."""

    name: str
    tree: CSGTree
    mesh: object
    kind: str = ""
    seed: int = 0


# ---------------------------------------------------------------------------------------------
# templates: each takes a numpy Generator and returns a CSGTree (sizes in mm)


def _box_part(rng: np.random.Generator) -> CSGTree:
    size = rng.uniform(20.0, 100.0, 3)
    return CSGTree.leaf(Primitive.box((0, 0, 0), size, name="block"))


def _plate_holes(rng: np.random.Generator) -> CSGTree:
    lx, ly, t = rng.uniform(50, 120), rng.uniform(40, 100), rng.uniform(3, 12)
    k = int(rng.integers(1, 5))
    radius = rng.uniform(2.0, min(lx, ly) / 10)
    centres = _spread_points(rng, k, (lx / 2 - radius - 3, ly / 2 - radius - 3), 2 * radius + 3)
    plate = Primitive.box((0, 0, t / 2), (lx, ly, t), name="plate")
    holes = [Primitive.cylinder((x, y, t / 2), _Z, radius, 1.6 * t, name=f"hole{i}")
             for i, (x, y) in enumerate(centres)]
    return CSGTree.difference(plate, *holes)


def _flange(rng: np.random.Generator) -> CSGTree:
    radius, t = rng.uniform(30, 60), rng.uniform(6, 15)
    bore = rng.uniform(0.2, 0.35) * radius
    hole = rng.uniform(0.06, 0.09) * radius
    circle = 0.5 * (bore + radius)
    k = int(rng.integers(3, 7))
    phase = rng.uniform(0, 2 * np.pi / k)
    disc = Primitive.cylinder((0, 0, t / 2), _Z, radius, t, name="disc")
    centre = Primitive.cylinder((0, 0, t / 2), _Z, bore, 1.6 * t, name="bore")
    bolts = [Primitive.cylinder((circle * np.cos(a), circle * np.sin(a), t / 2), _Z, hole, 1.6 * t,
                                name=f"bolt{i}")
             for i, a in enumerate(phase + 2 * np.pi * np.arange(k) / k)]
    return CSGTree.difference(disc, centre, *bolts)


def _l_bracket(rng: np.random.Generator) -> CSGTree:
    length, width, t = rng.uniform(40, 100), rng.uniform(20, 60), rng.uniform(4, 12)
    height = rng.uniform(30, 80)
    base = Primitive.box((length / 2, 0, t / 2), (length, width, t), name="base")
    upright = Primitive.box((t / 2, 0, height / 2), (t, width, height), name="upright")
    solid = CSGTree.union(base, upright)
    holes = []
    r = rng.uniform(2.5, min(width, length - t) / 6)
    if rng.random() < 0.7:
        holes.append(Primitive.cylinder((t + (length - t) / 2, 0, t / 2), _Z, r, 1.6 * t, name="base_hole"))
    if rng.random() < 0.5:
        holes.append(Primitive.cylinder((t / 2, 0, t + (height - t) / 2), _X, min(r, (height - t) / 4),
                                        1.6 * t, name="upright_hole"))
    return CSGTree.difference(solid, *holes)


def _shaft_collar(rng: np.random.Generator) -> CSGTree:
    r, length = rng.uniform(5, 15), rng.uniform(60, 150)
    collar_r, collar_t = rng.uniform(1.6, 2.5) * r, rng.uniform(5, 15)
    z = rng.uniform(-0.3, 0.3) * length
    shaft = Primitive.cylinder((0, 0, 0), _Z, r, length, name="shaft")
    collar = Primitive.cylinder((0, 0, z), _Z, collar_r, collar_t, name="collar")
    return CSGTree.union(shaft, collar)


def _pipe_tee(rng: np.random.Generator) -> CSGTree:
    radius = rng.uniform(10, 25)
    length = rng.uniform(4, 8) * radius
    branch_r = rng.uniform(0.6, 0.9) * radius
    height = rng.uniform(1.5, 3.0) * radius
    wall = rng.uniform(0.12, 0.25) * radius
    main = Primitive.cylinder((0, 0, 0), _X, radius, length, name="main")
    branch = Primitive.cylinder((0, 0, height / 2), _Z, branch_r, height, name="branch")
    main_bore = Primitive.cylinder((0, 0, 0), _X, radius - wall, 1.1 * length, name="main_bore")
    branch_bore = Primitive.cylinder((0, 0, 0.55 * height), _Z, branch_r - wall, 1.1 * height,
                                     name="branch_bore")
    return CSGTree.difference(CSGTree.union(main, branch), main_bore, branch_bore)


def _block_pocket(rng: np.random.Generator) -> CSGTree:
    size = np.array([rng.uniform(40, 100), rng.uniform(30, 80), rng.uniform(15, 40)])
    wall = rng.uniform(0.12, 0.25) * size[:2].min()
    depth = rng.uniform(0.3, 0.7) * size[2]
    pocket_size = np.array([size[0] - 2 * wall, size[1] - 2 * wall, depth + 5.0])
    block = Primitive.box((0, 0, size[2] / 2), size, name="block")
    pocket = Primitive.box((0, 0, size[2] - depth + pocket_size[2] / 2), pocket_size, name="pocket")
    cuts = [pocket]
    if rng.random() < 0.5:
        r = rng.uniform(0.1, 0.3) * pocket_size[:2].min()
        cuts.append(Primitive.cylinder((0, 0, size[2] / 2), _Z, r, 1.2 * size[2], name="through_hole"))
    return CSGTree.difference(block, *cuts)


def _rounded_block(rng: np.random.Generator) -> CSGTree:
    size = rng.uniform(20, 80, 3)
    block = Primitive.box((0, 0, 0), size, name="block")
    rounding = Primitive.from_template("rounded_box", (0, 0, 0), size / 2 * rng.uniform(1.03, 1.1), name="round")
    return CSGTree.intersection(block, rounding)


def _sphere_on_box(rng: np.random.Generator) -> CSGTree:
    size = np.array([rng.uniform(30, 80), rng.uniform(30, 80), rng.uniform(10, 40)])
    r = rng.uniform(0.2, 0.4) * size[:2].min()
    xy = rng.uniform(-1, 1, 2) * (size[:2] / 2 - r)
    box = Primitive.box((0, 0, size[2] / 2), size, name="base")
    ball = Primitive.sphere((xy[0], xy[1], size[2] + rng.uniform(-0.5, 0.5) * r), r, name="ball")
    return CSGTree.union(box, ball)


_TEMPLATES: dict[str, Callable[[np.random.Generator], CSGTree]] = {
    "box": _box_part, "plate_holes": _plate_holes, "flange": _flange, "l_bracket": _l_bracket,
    "shaft_collar": _shaft_collar, "pipe_tee": _pipe_tee, "block_pocket": _block_pocket,
    "rounded_block": _rounded_block, "sphere_on_box": _sphere_on_box,
}
#: Scene template names.
SCENE_KINDS: tuple[str, ...] = tuple(_TEMPLATES)
#: Inclusive (min, max) number of primitives of each template.
SCENE_PRIMITIVES: dict[str, tuple[int, int]] = {
    "box": (1, 1), "plate_holes": (2, 5), "flange": (5, 8), "l_bracket": (2, 4), "shaft_collar": (2, 2),
    "pipe_tee": (4, 4), "block_pocket": (2, 3), "rounded_block": (2, 2), "sphere_on_box": (2, 2),
}


# ---------------------------------------------------------------------------------------------
# public API


def make_scene(kind: str, seed: int, *, random_pose: bool = False, n_theta: int = 128, n_phi: int = 64,
               grid: float = 0.0) -> Scene:
    """Build one part of template ``kind`` from ``seed``.

    Parameters
    ----------
    kind : str
        One of :data:`SCENE_KINDS`, or of :data:`csgfit.synthetic.freeform_parts.FREEFORM_KINDS` (parts whose body is one
        free-form supershape: polygon prisms, star knobs, gear-like discs, rounded plates, rounded blocks,
        domes).
    seed : int
    random_pose : bool
        Apply a random rotation and a translation of up to 50 mm to the whole part (default: the
        part's own axis-aligned frame).
    n_theta, n_phi : int
        Mesh grid of the primitives for ``Scene.mesh``.
    grid : float
        > 0: a part drawn on a designer's grid (mm): diameters, edges, lengths and the positions of faces and
        centres rounded to it (:func:`csgfit.assemble.snap.design_grid`), before the pose. 0 (default): as drawn.
    """
    from .freeform_parts import FREEFORM_KINDS, FREEFORM_TEMPLATES

    if kind not in _TEMPLATES and kind not in FREEFORM_TEMPLATES:
        raise ParameterError(f"unknown scene kind {kind!r}; expected one of {', '.join(SCENE_KINDS + FREEFORM_KINDS)}")
    if kind in _TEMPLATES:
        rng = np.random.default_rng([int(seed), SCENE_KINDS.index(kind)])
        tree = _TEMPLATES[kind](rng)
    else:  # free-form bodies (csgfit.synthetic.freeform_parts): a stream of their own
        rng = np.random.default_rng([int(seed), 100 + FREEFORM_KINDS.index(kind)])
        tree = FREEFORM_TEMPLATES[kind](rng)
    if grid < 0 or not np.isfinite(grid):
        raise ParameterError(f"scene grid must be a length >= 0 (0: off), got {grid!r}")
    if grid > 0:
        from ..assemble.snap import design_grid

        tree = design_grid(tree, grid)
    if random_pose:
        from scipy.spatial.transform import Rotation

        rot = Rotation.random(random_state=rng).as_matrix()
        tree = tree.transformed(rot, rng.uniform(-50, 50, 3))
    mesh = mesh_of(tree, n_theta=n_theta, n_phi=n_phi, allow_empty=False)
    return Scene(f"{kind}_s{int(seed):06d}", tree, mesh, kind, int(seed))


def random_scene(seed: int, *, random_pose: bool = False, n_theta: int = 128, n_phi: int = 64,
                 grid: float = 0.0) -> Scene:
    """A part of a template drawn from ``seed`` (see :func:`make_scene`)."""
    kind = SCENE_KINDS[int(np.random.default_rng(seed).integers(len(SCENE_KINDS)))]
    return make_scene(kind, seed, random_pose=random_pose, n_theta=n_theta, n_phi=n_phi, grid=grid)


def scan_scene(scene: "Scene | object", n_points: int = 20000, seed: int = 0, noise: float = 0.0,
               outliers: float = 0.0, n_views: int = 0, density: str = "uniform") -> tuple[np.ndarray, np.ndarray]:
    """Simulated scan: seeded area-uniform samples of the part's surface with outward face normals.

    Parameters
    ----------
    scene : Scene or trimesh.Trimesh
    n_points : int
        Points returned (fewer only if the visible surface is tiny, see ``n_views``).
    seed : int
    noise : float
        Gaussian noise sigma as a fraction of the bounding-box diagonal (0.005 = 0.5 %).
    outliers : float
        Fraction of the points replaced by uniform points in the enlarged bounding box (random normals).
    n_views : int
        0: the whole surface. k > 0: only points seen by k random cameras (ray casting, open3d).
    density : {"uniform", "nonuniform"}
        "nonuniform" thins the cloud along a random direction (density ratio ~20 across the part).

    Returns
    -------
    points, normals : ndarray (n, 3) float64
        Normals are the true surface normals (also for noisy points).
    """
    mesh = getattr(scene, "mesh", scene)
    _check_scan_args(n_points, noise, outliers, n_views, density)
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    diag = float(np.linalg.norm(hi - lo))
    n_out = int(round(outliers * n_points))
    need = n_points - n_out
    pool = need if (n_views == 0 and density == "uniform") else 3 * need
    cams = _cameras(rng, (lo + hi) / 2, diag, n_views)
    while True:
        pts, fidx = _sample(mesh, pool, int(rng.integers(2**31)))
        nrm = np.asarray(mesh.face_normals[fidx], dtype=np.float64)
        keep = _visible(mesh, pts, nrm, cams, diag) if n_views else np.ones(len(pts), bool)
        if keep.sum() >= need or pool >= 64 * need:
            break
        pool *= 4
    idx = np.nonzero(keep)[0]
    weights = _density_weights(rng, pts[idx], (lo + hi) / 2, diag) if density == "nonuniform" else None
    idx = np.sort(idx[_choose(rng, len(idx), need, weights)])
    pts, nrm = pts[idx], nrm[idx]
    if noise > 0:
        pts = pts + rng.normal(0.0, noise * diag, pts.shape)
    if n_out:
        span = (hi - lo) * 1.1
        extra = (lo + hi) / 2 + (rng.random((n_out, 3)) - 0.5) * span
        en = rng.normal(size=(n_out, 3))
        en /= np.linalg.norm(en, axis=1, keepdims=True)
        order = rng.permutation(len(pts) + n_out)
        pts, nrm = np.concatenate([pts, extra])[order], np.concatenate([nrm, en])[order]
    return np.ascontiguousarray(pts), np.ascontiguousarray(nrm)


def write_scene(scene: Scene, out_dir: str | os.PathLike, *, n_points: int = 20000, seed: int | None = None,
                scanner: ScannerConfig | None = None, **scan_kwargs) -> Path:
    """Write ``<out_dir>/<name>/{scan.ply, mesh.ply, tree.json}``; returns the scene folder.

    ``seed`` (default: the scene's seed) and ``scan_kwargs`` go to :func:`scan_scene`. With ``scanner`` the
    scan comes from :func:`virtual_scan` instead (about ``n_points`` points, xyz only) and ``mesh.ply`` and
    ``tree.json`` hold the ground truth in the scan's frame (:func:`posed_tree`); ``scan_kwargs`` must then
    be empty.
    """
    from ..csg.serialize import InputSummary, write_tree_json
    from ..exchange.export import export_mesh
    from ..exchange.io import write_cloud

    seed = scene.seed if seed is None else int(seed)
    folder = Path(out_dir) / scene.name
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create scene folder {str(folder)!r}: {exc.strerror or exc}") from None
    config = {"kind": scene.kind, "scene_seed": scene.seed, "n_points": n_points, **scan_kwargs}
    tree, mesh = scene.tree, scene.mesh
    if scanner is None:
        pts, nrm = scan_scene(scene, n_points, seed=seed, **scan_kwargs)
    else:
        if scan_kwargs:
            raise ParameterError(f"scanner scans take no scan_scene options, got {', '.join(sorted(scan_kwargs))}")
        scan = virtual_scan(scene.mesh, replace(scanner, points=int(n_points)), seed)
        pts, nrm, mesh, tree = scan.points, None, scan.mesh, posed_tree(scene.tree, scan)
        config.update(scanner=scan.config.to_dict(), pose=scan.pose.tolist(), scale=scan.scale)
    write_cloud(folder / "scan.ply", pts, nrm)
    export_mesh(mesh, folder / "mesh.ply")
    metrics = {"n_prims": tree.n_primitives, "volume": float(mesh.volume), "area": float(mesh.area)}
    write_tree_json(folder / "tree.json", tree, input=InputSummary.from_points(pts, "scan.ply"),
                    metrics=metrics, pipeline={"name": "scenes", "config": config}, seed=seed)
    return folder


def write_scenes(n: int, seed: int, out_dir: str | os.PathLike, *, n_points: int = 20000,
                 random_pose: bool = False, progress: bool = True, scanner: ScannerConfig | None = None,
                 **scan_kwargs) -> list[Path]:
    """Write ``n`` random scenes (distinct seeds drawn from ``seed``) under ``out_dir``; returns their folders.

    ``scan_kwargs`` (noise, outliers, n_views, density) go to :func:`scan_scene`; ``scanner`` scans with
    :func:`virtual_scan` instead (see :func:`write_scene`). A rich progress bar is shown on stderr unless
    ``progress`` is False.
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    if not (isinstance(n, (int, np.integer)) and n >= 0):
        raise ParameterError(f"number of scenes must be an integer >= 0, got {n!r}")
    seeds = np.random.default_rng(seed).choice(1_000_000, size=int(n), replace=False)
    folders = []
    columns = (TextColumn("[bold]scenes[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.description}"))
    with Progress(*columns, console=Console(stderr=True), disable=not progress) as bar:
        task = bar.add_task("", total=int(n))
        for s in seeds:
            scene = random_scene(int(s), random_pose=random_pose)
            bar.update(task, description=scene.name)
            folders.append(write_scene(scene, out_dir, n_points=n_points, scanner=scanner, **scan_kwargs))
            bar.advance(task)
    return folders


def posed_tree(tree: CSGTree, scan: VirtualScan) -> CSGTree:
    """The ground-truth tree of a scanned part in the scan's frame: scaled by ``scan.scale``, then posed."""
    s = scan.scale
    scaled = tree.map_primitives(lambda p: replace(p, translation=p.translation * s, scale=p.scale * s))
    return scaled.transformed(scan.pose[:3, :3], scan.pose[:3, 3])


# ---------------------------------------------------------------------------------------------
# helpers


def _spread_points(rng: np.random.Generator, k: int, half: tuple[float, float], min_dist: float) -> list:
    """Up to k points in [-hx, hx] x [-hy, hy] at least ``min_dist`` apart (seeded rejection sampling)."""
    out: list[np.ndarray] = []
    for _ in range(200):
        if len(out) == k:
            break
        p = rng.uniform(-1, 1, 2) * np.maximum(half, 0.0)
        if all(np.linalg.norm(p - q) >= min_dist for q in out):
            out.append(p)
    return out or [np.zeros(2)]


def _check_scan_args(n_points, noise, outliers, n_views, density) -> None:
    if not (isinstance(n_points, (int, np.integer)) and n_points > 0):
        raise ParameterError(f"n_points must be an integer > 0, got {n_points!r}")
    if not 0.0 <= noise <= 0.2:
        raise ParameterError(f"noise must be a fraction of the diagonal in [0, 0.2], got {noise!r}")
    if not 0.0 <= outliers < 1.0:
        raise ParameterError(f"outliers must be a fraction in [0, 1), got {outliers!r}")
    if not (isinstance(n_views, (int, np.integer)) and 0 <= n_views <= 64):
        raise ParameterError(f"n_views must be an integer in [0, 64], got {n_views!r}")
    if density not in ("uniform", "nonuniform"):
        raise ParameterError(f"density must be 'uniform' or 'nonuniform', got {density!r}")


def _sample(mesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    pts, fidx = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64), np.asarray(fidx)


def _cameras(rng: np.random.Generator, centre: np.ndarray, diag: float, k: int) -> np.ndarray:
    d = rng.normal(size=(k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return centre + 2.0 * diag * d


def _visible(mesh, pts: np.ndarray, nrm: np.ndarray, cams: np.ndarray, diag: float) -> np.ndarray:
    """Points seen by at least one camera: front-facing and first ray hit at the point itself."""
    import open3d as o3d

    scene = raycasting_scene(mesh)
    seen = np.zeros(len(pts), bool)
    tol = 1e-3 * diag
    for cam in cams:
        ray = pts - cam
        dist = np.linalg.norm(ray, axis=1)
        rays = np.hstack([np.broadcast_to(cam, pts.shape), ray / dist[:, None]]).astype(np.float32)
        t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        seen |= (np.einsum("ij,ij->i", nrm, -ray) > 0) & (t_hit >= dist - tol)
    return seen


def _density_weights(rng: np.random.Generator, pts: np.ndarray, centre: np.ndarray, diag: float) -> np.ndarray:
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    return np.exp(3.0 * ((pts - centre) @ d) / diag * 2.0)


def _choose(rng: np.random.Generator, n: int, k: int, weights: np.ndarray | None) -> np.ndarray:
    """k of n indices without replacement, with probability ~ weights (Efraimidis-Spirakis keys)."""
    if k >= n:
        return np.arange(n)
    keys = np.log(rng.random(n)) / (weights if weights is not None else 1.0)
    return np.argpartition(-keys, k)[:k]
