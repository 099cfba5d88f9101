"""A CSG primitive: one supershape with a pose (rotation, translation) and a per-axis scale.

All shape math is :mod:`regpn.supershape`'s; this module only moves points between the world and
the primitive's local frame, ``local = R^T (p - t) / s``, and back, ``p = R (s * local) + t``.

Cones (frustums) and tori are not supershapes: their ``shape`` is one parameter (cone taper, torus tube
ratio) and their unit shapes live in :mod:`csgfit.csg.revolved`.

Boxes, cylinders, spheres and rounded boxes are supershapes with fixed symmetry numbers and
exponents (:data:`KIND_PARAMS`). Box-like shapes use the bounded exponent
:data:`BOX_EXPONENT` = 100 (0.02 % inside-test disagreement with the exact cube)
and are meshed on corner-aligned grids (``n_theta % 8 == 0``, ``n_phi % 4 == 0``), so that box
corners and cylinder rims lie on mesh vertices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import Any, Mapping, Sequence

import numpy as np

from regpn import supershape as ss
from regpn.params import PARAM_NAMES, TEMPLATES
from regpn.params import ParameterError as _RegpnParameterError
from regpn.params import validate_params

from . import revolved
from ..exceptions import ParameterError
from ..geometry import rotation_to_axis

__all__ = ["Primitive", "KINDS", "KIND_PARAMS", "BOX_EXPONENT", "EXACT_EXPONENT", "DEFAULT_RESOLUTION", "kind_params",
           "exact_kind",
           "quaternion_from_matrix", "matrix_from_quaternion"]

#: Primitive labels; "supershape" is any free shape; "cone" and "torus" are not supershapes.
KINDS: tuple[str, ...] = ("box", "cylinder", "sphere", "rounded_box", "supershape", "cone", "torus")
#: Exponent of box faces and cylinder caps: large enough to be flat (0.02 % inside-test disagreement with the
#: exact cube), bounded (a free exponent runs off on clean data or absorbs noise as rounding).
BOX_EXPONENT = 100.0
#: Smallest flat-face exponent of a box or cylinder that is the exact solid (:func:`exact_kind`): written so to CAD
#: files and meshed so for evaluation.
EXACT_EXPONENT = 50.0
#: Default mesh grid (n_theta, n_phi); corner-aligned.
DEFAULT_RESOLUTION = (128, 64)
#: Kinds whose meshes need corner-aligned grids.
_ALIGNED_KINDS = frozenset({"box", "cylinder", "rounded_box"})
#: Kinds whose tree.json leaves carry named dimensions ("dims").
_DIMENSIONED_KINDS = frozenset({"box", "cylinder", "sphere", "cone", "torus"})


def kind_params(kind: str, exponent: float = BOX_EXPONENT) -> np.ndarray:
    """The 10 shape parameters of a template kind with its flat-face exponent set to ``exponent``.

    * box: m = M = 4, all n = exponent: the cube [-1, 1]^3 (corners rounded by 3^(-1/n)).
    * cylinder: circle in θ (m = 4, n = 2), square in φ (M = 4, N = exponent): radius 1, z in [-1, 1].
    * sphere: all n = 2, radius 1. rounded_box: n = 8 superellipsoid (``exponent`` is ignored).

    Shapes: -> (10,) float64.
    """
    if kind == "box":
        return np.array([4, exponent, exponent, exponent, 4, exponent, exponent, exponent, 1, 1], float)
    if kind == "cylinder":
        return np.array([4, 2, 2, 2, 4, exponent, exponent, exponent, 1, 1], float)
    if kind in ("sphere", "rounded_box"):
        return TEMPLATES[kind].astype(np.float64).copy()
    raise ParameterError(f"unknown primitive template {kind!r}; expected one of box, cylinder, sphere, rounded_box")


KIND_PARAMS: dict[str, np.ndarray] = {k: kind_params(k) for k in ("box", "cylinder", "sphere", "rounded_box")}


def exact_kind(prim: "Primitive") -> str | None:
    """``"box"``, ``"cylinder"`` or ``"sphere"`` when the primitive's supershape is that solid in its local
    frame (the cube [-1, 1]^3, the unit-radius cylinder with z in [-1, 1], the unit sphere), else None.

    Flat faces count as exact from the exponent :data:`EXACT_EXPONENT` on: the template's 100 leaves the box
    0.05 % of its volume short of the cube, the cylinder 0.03 % (rounded edges and corners); CAD output
    (STEP, parametric OpenSCAD) writes the exact solid, and evaluation (:meth:`Primitive.to_manifold`) meshes
    it. The kind label is not consulted: a rounded box or a free shape is never exact, a "supershape" with a
    box's parameters is a box. Cones and tori are always exact (``"cone"``, ``"torus"``).
    """
    if prim.kind in ("cone", "torus"):
        return prim.kind
    m, n1, n2, n3, big_m, big_n1, big_n2, big_n3, a, b = (float(v) for v in prim.shape)
    if a != 1.0 or b != 1.0:
        return None
    circle = (n1, n2, n3) == (2.0, 2.0, 2.0)  # r = 1 for every m
    square = m == 4.0 and n1 == n2 == n3 >= EXACT_EXPONENT
    flat = big_m == 4.0 and big_n1 == big_n2 == big_n3 >= EXACT_EXPONENT
    if square and flat:
        return "box"
    if circle and flat:
        return "cylinder"
    if circle and (big_n1, big_n2, big_n3) == (2.0, 2.0, 2.0):
        return "sphere"
    return None



@dataclass(frozen=True, eq=False)
class Primitive:
    """One supershape with a pose.

    Attributes
    ----------
    shape : ndarray (10,) or (1,)
        Supershape parameters [m, n1, n2, n3, M, N1, N2, N3, a, b]; for a cone [taper], a torus [tube]
        (:mod:`csgfit.csg.revolved`).
    translation : ndarray (3,)
        World position of the local origin.
    rotation : ndarray (4,)
        Unit quaternion (w, x, y, z) rotating local axes into the world.
    scale : ndarray (3,)
        Per-axis scale (> 0) applied in the local frame before the rotation.
    kind : str
        Label, one of :data:`KINDS`.
    name : str
        Optional label.
    """

    shape: np.ndarray
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    kind: str = "supershape"
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind in revolved.REVOLVED_KINDS:
            shape = np.asarray(self.shape, dtype=np.float64).reshape(-1)
            if shape.shape != (1,):
                raise ParameterError(f"{self.kind} shape must be one parameter "
                                     f"({revolved.PARAM[self.kind]}), got shape {shape.shape}")
            problem = revolved.check_param(self.kind, shape[0])
            if problem:
                raise ParameterError(problem)
        else:
            try:
                shape = validate_params(self.shape)
            except _RegpnParameterError as exc:
                raise ParameterError(str(exc)) from None
            if shape.shape != (10,):
                raise ParameterError(f"primitive shape must have 10 parameters, got shape {shape.shape}")
        t = _vector(self.translation, 3, "translation")
        s = _vector(self.scale, 3, "scale", allow_scalar=True)
        if np.any(s <= 0):
            raise ParameterError(f"primitive scale must be > 0 on every axis, got {s.tolist()}")
        q = _vector(_as_quaternion(self.rotation), 4, "rotation")
        norm = float(np.linalg.norm(q))
        if norm < 1e-12:
            raise ParameterError("primitive rotation quaternion has zero length")
        if abs(norm - 1.0) > 1e-12:  # keep an already-unit quaternion bit-exact (tree.json round trips)
            q = q / norm
        if self.kind not in KINDS:
            raise ParameterError(f"unknown primitive kind {self.kind!r}; expected one of {', '.join(KINDS)}")
        for name, arr in (("shape", shape), ("translation", t), ("rotation", q), ("scale", s)):
            arr = np.array(arr, dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "name", str(self.name))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def box(cls, center: Sequence[float], size: Sequence[float], rotation: Any = None, *,
            exponent: float = BOX_EXPONENT, name: str = "") -> "Primitive":
        """Box with full edge lengths ``size`` (3,) centred at ``center``; ``rotation``: quaternion or 3x3."""
        size = _vector(size, 3, "size")
        return cls(kind_params("box", exponent), center, _as_quaternion(rotation), size / 2.0, "box", name)

    @classmethod
    def cylinder(cls, center: Sequence[float], axis: Sequence[float], radius: float, height: float, *,
                 exponent: float = BOX_EXPONENT, name: str = "") -> "Primitive":
        """Cylinder of ``radius`` and full ``height`` along ``axis`` (any length), centred at ``center``."""
        _check_positive(radius, "cylinder radius")
        _check_positive(height, "cylinder height")
        q = quaternion_from_matrix(_frame_for_axis(axis))
        return cls(kind_params("cylinder", exponent), center, q, [radius, radius, height / 2.0], "cylinder", name)

    @classmethod
    def sphere(cls, center: Sequence[float], radius: float, *, name: str = "") -> "Primitive":
        """Sphere of ``radius`` at ``center``."""
        _check_positive(radius, "sphere radius")
        return cls(kind_params("sphere"), center, _identity_quaternion(), [radius] * 3, "sphere", name)

    @classmethod
    def cone(cls, center: Sequence[float], axis: Sequence[float], radius_bottom: float, radius_top: float,
             height: float, *, name: str = "") -> "Primitive":
        """Frustum of full ``height`` centred at ``center``: ``radius_bottom`` at the end toward ``-axis``,
        ``radius_top`` toward ``+axis`` (either may be 0, not both; the axis is flipped so that the local
        bottom is the wider end)."""
        _check_positive(height, "cone height")
        r0, r1 = float(radius_bottom), float(radius_top)
        if not (math.isfinite(r0) and math.isfinite(r1) and min(r0, r1) >= 0 and max(r0, r1) > 0):
            raise ParameterError(f"cone radii must be finite, >= 0 and not both 0, got {r0!r}, {r1!r}")
        axis = np.asarray(axis, dtype=np.float64)
        if r1 > r0:
            r0, r1, axis = r1, r0, -axis
        q = quaternion_from_matrix(_frame_for_axis(axis))
        return cls(np.array([r1 / r0]), center, q, [r0, r0, height / 2.0], "cone", name)

    @classmethod
    def torus(cls, center: Sequence[float], axis: Sequence[float], major_radius: float, minor_radius: float, *,
              name: str = "") -> "Primitive":
        """Ring torus about ``axis`` through ``center``: tube of ``minor_radius`` around the circle of
        ``major_radius`` (minor < major)."""
        _check_positive(major_radius, "torus major radius")
        _check_positive(minor_radius, "torus minor radius")
        q = quaternion_from_matrix(_frame_for_axis(axis))
        return cls(np.array([minor_radius / major_radius]), center, q, [major_radius] * 3, "torus", name)

    @classmethod
    def from_template(cls, kind: str, center: Sequence[float] = (0.0, 0.0, 0.0),
                      scale: Sequence[float] | float = (1.0, 1.0, 1.0), rotation: Any = None, *,
                      exponent: float = BOX_EXPONENT, name: str = "") -> "Primitive":
        """Template kind (box, cylinder, sphere, rounded_box) with half-extents ``scale`` (local unit shape)."""
        return cls(kind_params(kind, exponent), center, _as_quaternion(rotation), scale, kind, name)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Primitive":
        """Inverse of :meth:`to_dict`. Raises KeyError/TypeError/ParameterError on bad content."""
        params = d["params"]
        kind = str(d["type"])
        names = (revolved.PARAM[kind],) if kind in revolved.REVOLVED_KINDS else PARAM_NAMES
        missing = [p for p in names if p not in params]
        if missing:
            raise ParameterError(f"primitive params missing: {', '.join(missing)}")
        pose = d["pose"]
        return cls(shape=np.array([float(params[p]) for p in names]),
                   translation=np.asarray(pose["translation"], dtype=np.float64),
                   rotation=np.asarray(pose["quaternion"], dtype=np.float64),
                   scale=np.asarray(pose["scale"], dtype=np.float64),
                   kind=kind, name=str(d.get("name", "")))

    # ------------------------------------------------------------------ frames
    @cached_property
    def matrix(self) -> np.ndarray:
        """Rotation matrix R (3, 3) of :attr:`rotation`."""
        return matrix_from_quaternion(self.rotation)

    def to_local(self, points):
        """World -> local frame: ``R^T (p - t) / s``.

        Shapes: points (..., 3) -> (..., 3).
        """
        p = np.asarray(points, dtype=np.float64)
        return ((p - self.translation) @ self.matrix) / self.scale

    def to_world(self, points):
        """Local -> world frame: ``R (s * local) + t``.

        Shapes: points (..., 3) -> (..., 3).
        """
        p = np.asarray(points, dtype=np.float64)
        return (p * self.scale) @ self.matrix.T + self.translation

    def transformed(self, rotation: Any = None, translation: Sequence[float] = (0.0, 0.0, 0.0)) -> "Primitive":
        """This primitive after the rigid motion ``p -> Rg p + tg`` (Rg: quaternion or 3x3)."""
        rg = matrix_from_quaternion(_as_quaternion(rotation))
        q = quaternion_from_matrix(rg @ self.matrix)
        t = rg @ self.translation + _vector(translation, 3, "translation")
        return Primitive(self.shape, t, q, self.scale, self.kind, self.name)

    # ------------------------------------------------------------------ inside tests
    def inside_outside(self, points):
        """F of :func:`regpn.supershape.inside_outside` in the local frame (> 0 inside); cones and tori:
        :func:`csgfit.csg.revolved.inside_outside`.

        Shapes: points (..., 3) -> (...).
        """
        if self.kind in revolved.REVOLVED_KINDS:
            return revolved.inside_outside(self.kind, self.shape[0], self.to_local(points))
        return ss.inside_outside(self.to_local(points), self.shape)

    def contains(self, points) -> np.ndarray:
        """Boolean inside test (F >= 0 counts as inside).

        Shapes: points (..., 3) -> (...) bool.
        """
        return self.inside_outside(points) >= 0.0

    def surface_distance_approx(self, points) -> np.ndarray:
        """Radial distance ``R - |P|`` of the local frame measured in world units (> 0 inside).

        The local ray from the origin through P is mapped to the world, so the distance is exact
        along that ray, not the Euclidean distance to the surface.

        Shapes: points (..., 3) -> (...).
        """
        local = self.to_local(points)
        if self.kind in revolved.REVOLVED_KINDS:  # a local distance, scaled by the mean scale
            return revolved.inside_outside(self.kind, self.shape[0], local) * float(np.mean(self.scale))
        d = ss.radial_distance(local, self.shape)
        r = np.linalg.norm(local, axis=-1, keepdims=True)
        # at the origin surface_radius looks along +x; use the same direction here
        u = np.where(r > 0, local / np.where(r > 0, r, 1.0), np.array([1.0, 0.0, 0.0]))
        return d * np.linalg.norm(u * self.scale, axis=-1)

    # ------------------------------------------------------------------ meshes
    def mesh_resolution(self, n_theta: int = DEFAULT_RESOLUTION[0], n_phi: int = DEFAULT_RESOLUTION[1],
                        ) -> tuple[int, int]:
        """The grid actually used: box-like kinds round up to n_theta % 8 == 0 and n_phi % 4 == 0."""
        n_theta, n_phi = int(n_theta), int(n_phi)
        if n_theta < 3 or n_phi < 2:
            raise ParameterError(f"mesh resolution too small: n_theta={n_theta} (>= 3), n_phi={n_phi} (>= 2)")
        if self.kind in _ALIGNED_KINDS:
            n_theta, n_phi = -(-n_theta // 8) * 8, -(-n_phi // 4) * 4
        return n_theta, n_phi

    def to_mesh(self, n_theta: int = DEFAULT_RESOLUTION[0], n_phi: int = DEFAULT_RESOLUTION[1], *,
                resolution: tuple[int, int] | None = None, local: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Watertight outward triangle mesh in world coordinates (or the unit local frame if ``local``).

        ``resolution=(n_theta, n_phi)`` overrides the two counts. See :meth:`mesh_resolution`.

        Shapes: -> vertices (V, 3) float64, faces (F, 3) int64.
        """
        if resolution is not None:
            n_theta, n_phi = resolution
        if self.kind in revolved.REVOLVED_KINDS:
            verts, faces = revolved.local_mesh(self.kind, self.shape[0], *self.mesh_resolution(n_theta, n_phi))
        else:
            verts, faces = ss.mesh(self.shape, *self.mesh_resolution(n_theta, n_phi))
        return (verts if local else self.to_world(verts)), faces

    def to_manifold(self, n_theta: int = DEFAULT_RESOLUTION[0], n_phi: int = DEFAULT_RESOLUTION[1], *,
                    resolution: tuple[int, int] | None = None):
        """``manifold3d.Manifold`` of :meth:`solid_mesh` (through regpn's single conversion function)."""
        return ss.to_manifold(*self.solid_mesh(n_theta, n_phi, resolution=resolution))

    def solid_mesh(self, n_theta: int = DEFAULT_RESOLUTION[0], n_phi: int = DEFAULT_RESOLUTION[1], *,
                   resolution: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The world mesh that evaluation (:meth:`to_manifold`) and :meth:`aabb` use: :meth:`to_mesh`, except for
        exact boxes and cylinders (:func:`exact_kind`), which are the exact solid the CAD files hold: 12
        triangles for a box instead of the supershape grid's ~16,000, a prism of ``n_theta`` sides for a cylinder
        (its ``n_phi`` rows are all flat). Booleans of a tree of boxes then work on a few triangles a box instead of
        thousands.

        Shapes: -> vertices (V, 3) float64, faces (F, 3) int64.
        """
        if resolution is not None:
            n_theta, n_phi = resolution
        kind = exact_kind(self)  # cones and tori are their own kind here: meshed by to_mesh
        if kind in ("box", "cylinder"):
            verts, faces = _exact_unit_mesh(kind, self.mesh_resolution(n_theta, n_phi)[0])
            return self.to_world(verts), faces
        return self.to_mesh(n_theta, n_phi)

    def to_trimesh(self, n_theta: int = DEFAULT_RESOLUTION[0], n_phi: int = DEFAULT_RESOLUTION[1], *,
                   resolution: tuple[int, int] | None = None):
        """``trimesh.Trimesh`` of :meth:`to_mesh` (vertex order kept)."""
        return ss.to_trimesh(*self.to_mesh(n_theta, n_phi, resolution=resolution))

    def volume(self) -> float:
        """Exact volume of the posed shape: ``regpn.supershape.volume`` (cones, tori:
        :func:`csgfit.csg.revolved.unit_volume`) times sx * sy * sz."""
        if self.kind in revolved.REVOLVED_KINDS:
            return revolved.unit_volume(self.kind, self.shape[0]) * float(np.prod(self.scale))
        return float(ss.volume(self.shape)) * float(np.prod(self.scale))

    def aabb(self) -> np.ndarray:
        """World axis-aligned bounding box of the 128 x 64 :meth:`solid_mesh` vertices.

        Shapes: -> (2, 3) [min, max].
        """
        verts, _ = self.solid_mesh()
        return np.stack([verts.min(0), verts.max(0)])

    def dimensions(self) -> dict[str, float]:
        """Named dimensions in world units: box ``size_x/y/z`` (edges); cylinder ``radius``, ``height``;
        sphere ``radius``; cone ``radius_bottom``, ``radius_top``, ``height``; torus ``major_radius``,
        ``minor_radius``; other kinds their half-extents ``scale_x/y/z``. Non-circular sections (unequal
        x / y scales) report the mean radius."""
        s = [float(v) for v in self.scale]
        r = 0.5 * (s[0] + s[1])
        if self.kind == "box":
            return {"size_x": 2 * s[0], "size_y": 2 * s[1], "size_z": 2 * s[2]}
        if self.kind == "cylinder":
            return {"radius": r, "height": 2 * s[2]}
        if self.kind == "sphere":
            return {"radius": float(np.mean(s))}
        if self.kind == "cone":
            return {"radius_bottom": r, "radius_top": r * float(self.shape[0]), "height": 2 * s[2]}
        if self.kind == "torus":
            big = float(np.mean(s))
            return {"major_radius": big, "minor_radius": big * float(self.shape[0])}
        return {"scale_x": s[0], "scale_y": s[1], "scale_z": s[2]}

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """tree.json leaf: ``{"type", "name", "params": {m: .., ...}, "pose": {translation, quaternion, scale}}``
        (cones: ``params {"taper"}``, tori: ``{"tube"}``), with the informational ``dims`` (exact kinds) and
        ``description`` (:func:`csgfit.report.describe.describe`), which :meth:`from_dict` ignores."""
        names = (revolved.PARAM[self.kind],) if self.kind in revolved.REVOLVED_KINDS else PARAM_NAMES
        out: dict[str, Any] = {
            "type": self.kind,
            "params": {p: float(v) for p, v in zip(names, self.shape)},
            "pose": {"translation": [float(v) for v in self.translation],
                     "quaternion": [float(v) for v in self.rotation],
                     "scale": [float(v) for v in self.scale]},
        }
        if self.kind in _DIMENSIONED_KINDS:
            out["dims"] = self.dimensions()
        from ..report.describe import describe

        out["description"] = describe(self)
        if self.name:
            out["name"] = self.name
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Primitive):
            return NotImplemented
        return (self.kind == other.kind and self.name == other.name
                and all(np.array_equal(getattr(self, f), getattr(other, f))
                        for f in ("shape", "translation", "rotation", "scale")))

    def __hash__(self) -> int:
        return hash((self.kind, self.name, self.shape.tobytes(), self.translation.tobytes(),
                     self.rotation.tobytes(), self.scale.tobytes()))

    def __repr__(self) -> str:
        t = ", ".join(f"{v:.4g}" for v in self.translation)
        s = ", ".join(f"{v:.4g}" for v in self.scale)
        label = f" {self.name!r}" if self.name else ""
        return f"Primitive({self.kind}{label}, t=({t}), s=({s}))"


# ---------------------------------------------------------------------------------------------
# quaternion helpers (w, x, y, z)


def matrix_from_quaternion(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z).

    Shapes: (4,) -> (3, 3).
    """
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True).as_matrix()


def quaternion_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix.

    Shapes: (3, 3) -> (4,).
    """
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(r, dtype=np.float64)).as_quat(canonical=True, scalar_first=True)
    return q


def _identity_quaternion() -> np.ndarray:
    """The identity quaternion (1, 0, 0, 0)."""
    return np.array([1.0, 0.0, 0.0, 0.0])


def _as_quaternion(rotation: Any) -> np.ndarray:
    """None, a (4,) quaternion (w, x, y, z) or a (3, 3) rotation matrix -> (4,) quaternion."""
    if rotation is None:
        return _identity_quaternion()
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape == (3, 3):
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ParameterError("rotation matrix must be orthonormal with determinant +1")
        return quaternion_from_matrix(r)
    if r.shape == (4,):
        return r
    raise ParameterError(f"rotation must be a (4,) quaternion (w, x, y, z) or a (3, 3) matrix, got shape {r.shape}")


def _frame_for_axis(axis: Sequence[float]) -> np.ndarray:
    """A rotation taking local +z to ``axis`` (the smallest such rotation; deterministic)."""
    a = _vector(axis, 3, "axis")
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise ParameterError("cylinder axis has zero length")
    return rotation_to_axis(a / n)


def _vector(v: Any, n: int, what: str, allow_scalar: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"primitive {what} must be {n} numbers, got {v!r}") from None
    arr = np.full(n, float(arr)) if (arr.ndim == 0 and allow_scalar) else arr.reshape(-1)
    if arr.shape != (n,):
        raise ParameterError(f"primitive {what} must have {n} values, got shape {np.shape(v)}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"primitive {what} must be finite, got {arr.tolist()}")
    return arr


def _check_positive(v: float, what: str) -> None:
    if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(float(v)) and v > 0):
        raise ParameterError(f"{what} must be a finite number > 0, got {v!r}")


@lru_cache(maxsize=64)
def _exact_unit_mesh(kind: str, n_theta: int) -> tuple[np.ndarray, np.ndarray]:
    """The exact local solid of :func:`exact_kind`: the cube [-1, 1]^3 (12 triangles) or the unit-radius cylinder
    with z in [-1, 1] as a prism of ``n_theta`` sides (manifold3d's own constructors; read-only arrays).

    Shapes: -> vertices (V, 3) float64, faces (F, 3) int64
    """
    import manifold3d

    solid = (manifold3d.Manifold.cube((2.0, 2.0, 2.0), True) if kind == "box" else
             manifold3d.Manifold.cylinder(2.0, 1.0, 1.0, int(n_theta), True))
    mesh = solid.to_mesh64()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3).copy()
    verts.setflags(write=False)
    faces.setflags(write=False)
    return verts, faces
