"""Shared geometry: frames, closed-form circle / sphere / axis fits, surface sampling, distances to a mesh.

The one home of these helpers (segmentation, fitting, assembly, metrics and scenes import them from here).
Meshes are a ``trimesh.Trimesh`` or a ``(vertices (V, 3), faces (F, 3))`` pair.
"""
from __future__ import annotations

import hashlib
import weakref

import numpy as np

__all__ = ["orthonormal_basis", "frame_from_axis", "frame_from_two", "rotation_to_axis", "smallest_eigvec",
           "axis_from_normals", "circle_fit", "sphere_fit", "sample_surface", "raycasting_scene",
           "surface_distance", "content_key", "memo_on_mesh", "kdtree", "diagonal"]


# ------------------------------------------------------------------------------------------------ frames
def orthonormal_basis(axis: np.ndarray):
    """Two unit vectors completing each *unit* axis to a right-handed frame (e1, e2, axis).

    Shapes:
        axis (..., 3) -> e1 (..., 3), e2 (..., 3)
    """
    axis = np.asarray(axis, dtype=np.float64)
    helper = np.where((np.abs(axis[..., :1]) < 0.9), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, np.cross(axis, e1)


def frame_from_axis(axis) -> np.ndarray:
    """Rotation matrix whose third column is ``axis`` (any length) and first two :func:`orthonormal_basis`.

    Shapes:
        axis (3,) -> (3, 3), columns x, y, z
    """
    z = np.asarray(axis, dtype=np.float64)
    z = z / np.linalg.norm(z)
    x, y = orthonormal_basis(z)
    return np.stack([x, y, z], 1)


def frame_from_two(a, b) -> np.ndarray:
    """Right-handed frame with x along ``a`` and y along the part of ``b`` orthogonal to ``a`` (Gram-Schmidt).

    Shapes:
        a (3,), b (3,) -> (3, 3), columns x, y, z
    """
    a = a / np.linalg.norm(a)
    b = b - (b @ a) * a
    b = b / np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)], 1)


def rotation_to_axis(axis) -> np.ndarray:
    """The smallest rotation taking +z to the unit ``axis`` (Rodrigues; deterministic at +-z).

    Shapes:
        axis (3,), unit length -> (3, 3)
    """
    z = np.asarray(axis, dtype=np.float64)
    c = float(z[2])
    if c > 1.0 - 1e-15:
        return np.eye(3)
    if c < -1.0 + 1e-15:
        return np.diag([1.0, -1.0, -1.0])  # half turn about x
    k = np.array([-z[1], z[0], 0.0])  # e_z x z
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + kx + kx @ kx / (1.0 + c)


# ------------------------------------------------------------------------------------------------ fits
def smallest_eigvec(m: np.ndarray) -> np.ndarray:
    """Eigenvector of the smallest eigenvalue of a symmetric (3, 3) matrix (a plane normal from a covariance,
    a cylinder axis from a normal scatter)."""
    return np.linalg.eigh(m)[1][:, 0]


def axis_from_normals(normals: np.ndarray) -> np.ndarray:
    """Cylinder axis: the direction the normals avoid, i.e. the smallest eigenvector of ``N^T N`` (sign as the
    eigen-solver returns it).

    Shapes:
        normals (K, 3) -> (3,)
    """
    normals = np.asarray(normals, dtype=np.float64)
    return smallest_eigvec(normals.T @ normals)


def circle_fit(x, y, *, fallback: bool = False):
    """Algebraic (Kasa) least-squares circle through 2-D points: ``(cx, cy, r)``.

    When the fit is degenerate (collinear points): None, or with ``fallback=True`` the centroid and the mean
    distance to it.

    Shapes:
        x (K,), y (K,) -> three floats or None
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    try:
        sol = np.linalg.lstsq(np.c_[x, y, np.ones(len(x))], -(x * x + y * y), rcond=None)[0]
    except np.linalg.LinAlgError:  # pragma: no cover - lstsq on finite input does not raise
        sol = np.full(3, np.nan)
    cx, cy = -0.5 * sol[0], -0.5 * sol[1]
    r2 = cx * cx + cy * cy - sol[2]
    if np.isfinite(r2) and r2 > 0:
        return float(cx), float(cy), float(np.sqrt(r2))
    if not fallback:
        return None
    cx, cy = float(np.mean(x)), float(np.mean(y))
    return cx, cy, float(np.mean(np.hypot(x - cx, y - cy))) or 1e-6


def sphere_fit(points: np.ndarray):
    """Algebraic least-squares sphere through 3-D points: ``(centre (3,), r)``, or None when degenerate.

    Shapes:
        points (K, 3) -> (3,), float or None
    """
    p = np.asarray(points, dtype=np.float64)
    sol = np.linalg.lstsq(np.c_[p, np.ones(len(p))], -(p * p).sum(1), rcond=None)[0]
    c = -0.5 * sol[:3]
    r2 = c @ c - sol[3]
    if not (np.isfinite(r2) and r2 > 0):
        return None
    return c, float(np.sqrt(r2))


def diagonal(points) -> float:
    """Length of the points' bounding-box diagonal; 1.0 where it is 0 (one point, or all in one place), so that it
    can divide. Shapes: points (N, 3) with N >= 1 -> float"""
    P = np.asarray(points)
    return float(np.linalg.norm(P.max(0) - P.min(0))) or 1.0


# ------------------------------------------------------------------------------------------------ meshes
def sample_surface(mesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform samples of a triangle mesh with their unit face normals and face indices (seeded).

    Faces are drawn with probability proportional to area, points by ``sqrt``-warped barycentric coordinates.
    Raises ValueError when the mesh has no area.

    Shapes:
        -> points (n, 3), normals (n, 3), face index (n,)
    """
    V, F = _vertices_faces(mesh)
    tri = V[F]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    if len(tri) == 0 or not area2.sum() > 0:
        raise ValueError("cannot sample a mesh with no area")
    rng = np.random.default_rng(seed)
    fi = rng.choice(len(tri), size=int(n), p=area2 / area2.sum())
    r1, r2 = rng.random(int(n)), rng.random(int(n))
    s = np.sqrt(r1)
    w = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    return np.einsum("nk,nkj->nj", w, tri[fi]), cross[fi] / area2[fi, None], fi


def raycasting_scene(mesh):
    """An open3d ``RaycastingScene`` holding the mesh's triangles (float32, as open3d stores them)."""
    import open3d as o3d  # lazy: keeps `import csgfit` fast

    V, F = _vertices_faces(mesh)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    return scene


def surface_distance(mesh_or_scene, points: np.ndarray) -> np.ndarray:
    """Unsigned distance of each point to the mesh's surface (exact, open3d).

    A ``trimesh.Trimesh`` keeps the distances of its latest points (:func:`memo_on_mesh`): a fit asks for those
    of its final mesh and the scan three times (the snap check, the guard, the coverage).

    Shapes:
        points (N, 3) -> (N,) float64
    """
    query = np.ascontiguousarray(np.asarray(points)[:, :3], np.float32)

    def compute():
        import open3d as o3d

        scene = mesh_or_scene if hasattr(mesh_or_scene, "compute_distance") else raycasting_scene(mesh_or_scene)
        return scene.compute_distance(o3d.core.Tensor(query)).numpy().astype(np.float64)

    if hasattr(mesh_or_scene, "compute_distance") or isinstance(mesh_or_scene, tuple):
        return compute()
    return memo_on_mesh(mesh_or_scene, ("surface_distance", content_key(query)), compute).copy()


def content_key(a) -> bytes:
    """A digest of an array's dtype, shape and bytes (cache keys by content, not identity)."""
    a = np.ascontiguousarray(a)
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.view(np.uint8).reshape(-1))
    return h.digest()


_MESH_MEMO: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_KDTREES: dict = {}
_KDTREES_KEPT = 4


def kdtree(points):
    """A ``scipy.spatial.cKDTree`` of the points, the same object for the same contents while it is among the
    last few asked for: a fit measures its scan against every mesh it checks, several a fit, and building the
    tree each time would be paid again for the same points. Do not change the points of a tree from here
    (cKDTree keeps them)."""
    from scipy.spatial import cKDTree

    P = np.ascontiguousarray(points)
    key = content_key(P)
    tree = _KDTREES.pop(key, None)
    if tree is None:
        tree = cKDTree(P)
        while len(_KDTREES) >= _KDTREES_KEPT:
            _KDTREES.pop(next(iter(_KDTREES)))
    _KDTREES[key] = tree  # most recent last
    return tree


def memo_on_mesh(mesh, key, compute):
    """``compute()`` remembered for ``(mesh, key)`` while the mesh object lives and its vertices and faces keep
    their contents (checked by digest on every call, so a mesh changed in place is computed again); one value per
    ``key[0]`` (the latest). A mesh that cannot be weakly referenced is not remembered."""
    try:
        slots = _MESH_MEMO.setdefault(mesh, {})
    except TypeError:
        return compute()
    full = (content_key(mesh.vertices), content_key(mesh.faces), *key[1:])
    hit = slots.get(key[0])
    if hit is not None and hit[0] == full:
        return hit[1]
    value = compute()
    slots[key[0]] = (full, value)
    return value


def _vertices_faces(mesh) -> tuple[np.ndarray, np.ndarray]:
    V, F = (mesh.vertices, mesh.faces) if hasattr(mesh, "faces") else mesh
    return np.asarray(V, np.float64), np.asarray(F, np.int64)
