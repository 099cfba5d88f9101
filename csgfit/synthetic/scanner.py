"""A virtual 3D scanner: the point cloud a structured-light / time-of-flight sensor returns of a mesh.

    >>> from csgfit.synthetic.scanner import SCANNER_PRESETS, virtual_scan
    >>> scan = virtual_scan(mesh, SCANNER_PRESETS["full_noisy"], seed=0)
    >>> scan.points.shape, scan.pose, scan.scale       # xyz only, in the scan frame
    >>> scan.mesh                                       # the ground truth in the same frame

Sensor model (every length in the output units: model units times ``scale``, i.e. mm when ``diag_mm`` is set;
``diag`` is the part's bounding-box diagonal in its own frame, times ``scale``):

1. **Units and pose.** The part is centred on its bounding-box centre, scaled by ``scale`` (``diag_mm / diag``
   of the input, or 1) and, with ``random_pose``, turned by a seeded uniformly random rotation and moved by a
   translation uniform in ``[-diag, diag]^3``. ``VirtualScan.pose`` (4, 4) maps the scaled model
   (``scale * x``) to the scan frame; ``VirtualScan.mesh`` is the ground truth there.
2. **Viewpoints.** ``views`` pinhole cameras aim at the part's centre from ``distance`` diagonals away, the
   turntable axis being the scan frame's +z. With ``from_above`` all views sit at ``+elevation_deg`` (the
   underside is never seen); otherwise with ``flip`` the part is turned over once: ``ceil(views / 2)`` views
   at ``+elevation_deg``, the rest at ``-elevation_deg`` (the lower hemisphere), azimuths evenly spaced with
   a random phase, the two sets interleaved; with neither, the views are spread over the whole sphere
   (a seeded rotation of a Fibonacci spiral, a hand-held scanner).
3. **Pixel grid.** A square image of ``resolution`` x ``resolution`` pixels whose field of view just holds the
   part's bounding sphere. The resolution is chosen (a 64 x 64 probe, then up to two casts) so that all views
   together return about ``points`` surface points (within ~3 %); the views are not resampled after that.
4. **Returns.** One ray per pixel, first hit only (occlusion); a hit whose incidence angle (between the ray and
   the surface normal) exceeds ``grazing_deg`` returns nothing. Single-viewpoint model: the projector's
   shadow of a structured-light sensor and the turntable itself are not modelled.
5. **Range noise.** Each range gets Gaussian noise along its ray with sigma ``noise_frac * diag /
   cos(theta)``, the gain ``1 / cos(theta)`` capped at ``noise_gain_max``; so along the surface normal the
   noise is ``noise_frac * diag`` at every angle up to the cap.
6. **Registration.** Every view but the first (the reference the others are registered to) is moved by a
   rigid error: a rotation by ``registration_deg`` about a random axis through the part's centre, then a
   translation of ``registration_frac * diag`` in a random direction.
7. **Stray points.** ``stray_frac`` of the returned points are stray: ``1 - stray_uniform`` of them mixed
   pixels (flying points on the ray between two neighbouring pixels across a depth edge, at a depth uniform
   between the near surface and the far one, the background counted ``0.5 diag`` behind a silhouette), the
   rest uniform in the posed part's bounding box enlarged by 5 % per side. Mixed pixels move with their
   view's registration error; the uniform ones belong to no view (``view == -1``).

Everything is seeded: ``numpy.random.default_rng`` streams spawned from ``seed`` for the pose, the rig, the
noise, the registration, the stray points and the final order, so changing one setting leaves the other
draws unchanged (the same seed and the same settings give identical points).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from ..exceptions import ParameterError
from ..geometry import orthonormal_basis, raycasting_scene

__all__ = ["ScannerConfig", "VirtualScan", "SCANNER_PRESETS", "scanner_preset", "part_pose", "virtual_scan"]

_PROBE = 64  # pixels per side of the resolution probe
_MAX_RESOLUTION = 2048
_COUNT_TOL = 0.03  # a second cast when the first misses the target count by more than this
_EDGE_JUMP = 0.02  # a depth edge between neighbouring pixels: range jump above this fraction of the diagonal
_BACKGROUND = 0.5  # depth of the background behind a silhouette, in diagonals
_BBOX_MARGIN = 0.05


def _is_int(v) -> bool:  # here, not with the helpers: the presets below are checked at import
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


@dataclass(frozen=True)
class ScannerConfig:
    """Settings of :func:`virtual_scan` (see the module docstring for the sensor model).

    Attributes
    ----------
    views : int
        Number of camera positions (1-64). Default 6.
    from_above : bool
        Views only from the upper hemisphere (the part lies on the turntable; its underside is unseen);
        ``flip`` is then ignored. Default False.
    flip : bool
        The part is turned over once: half the views from the lower hemisphere. Default True.
    points : int
        About how many surface points all views return together. Default 20,000.
    noise_frac : float
        Range noise sigma at normal incidence as a fraction of the diagonal. Default 0.
    registration_frac, registration_deg : float
        Rigid registration error of each view after the first: translation (fraction of the diagonal) and
        rotation angle (degrees). Default 0, 0.
    stray_frac : float
        Fraction of the returned points that are stray (mixed pixels and uniform points), in [0, 0.5).
    grazing_deg : float
        Largest incidence angle that still returns a point, degrees in (0, 90]. Default 78.
    diag_mm : float or None
        Scale the part so that its bounding-box diagonal is this many mm; None keeps the model units.
    random_pose : bool
        Apply a seeded random rotation and translation to the part before scanning. Default True.
    elevation_deg : float
        Elevation of the turntable views above (below, when flipped) the horizontal plane. Default 35.
    distance : float
        Camera distance from the part's centre in diagonals (> 0.5). Default 2.
    noise_gain_max : float
        Cap of the grazing-angle noise gain ``1 / cos(theta)``. Default 5.
    stray_uniform : float
        Share of the stray points drawn uniformly in the bounding box (the others are mixed pixels). Default 0.2.
    """

    views: int = 6
    from_above: bool = False
    flip: bool = True
    points: int = 20000
    noise_frac: float = 0.0
    registration_frac: float = 0.0
    registration_deg: float = 0.0
    stray_frac: float = 0.0
    grazing_deg: float = 78.0
    diag_mm: float | None = None
    random_pose: bool = True
    elevation_deg: float = 35.0
    distance: float = 2.0
    noise_gain_max: float = 5.0
    stray_uniform: float = 0.2

    def __post_init__(self) -> None:
        checks = [
            ("views", _is_int(self.views) and 1 <= self.views <= 64, "an integer in [1, 64]"),
            ("points", _is_int(self.points) and 1 <= self.points <= 10_000_000, "an integer in [1, 1e7]"),
            ("noise_frac", 0.0 <= self.noise_frac <= 0.2, "a fraction of the diagonal in [0, 0.2]"),
            ("registration_frac", 0.0 <= self.registration_frac <= 0.2, "a fraction of the diagonal in [0, 0.2]"),
            ("registration_deg", 0.0 <= self.registration_deg <= 45.0, "degrees in [0, 45]"),
            ("stray_frac", 0.0 <= self.stray_frac < 0.5, "a fraction in [0, 0.5)"),
            ("grazing_deg", 0.0 < self.grazing_deg <= 90.0, "degrees in (0, 90]"),
            ("diag_mm", self.diag_mm is None or self.diag_mm > 0, "None or a length > 0 in mm"),
            ("elevation_deg", -90.0 <= self.elevation_deg <= 90.0, "degrees in [-90, 90]"),
            ("distance", self.distance > 0.5, "a multiple of the diagonal > 0.5"),
            ("noise_gain_max", self.noise_gain_max >= 1.0, "a gain >= 1"),
            ("stray_uniform", 0.0 <= self.stray_uniform <= 1.0, "a fraction in [0, 1]"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ParameterError(f"scanner {name} must be {expected}, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: Scanner settings of the scan benchmarks: full coverage (6 views, the part flipped once) clean and with
#: the corruption of a good structured-light scan (noise 0.05 % of the diagonal, registration 0.05 % / 0.05
#: degrees, 0.5 % stray points), and 4 views from above only with the same corruption.
SCANNER_PRESETS: dict[str, ScannerConfig] = {
    "full_clean": ScannerConfig(),
    "full_noisy": ScannerConfig(noise_frac=0.0005, registration_frac=0.0005, registration_deg=0.05,
                                stray_frac=0.005),
    "top4_noisy": ScannerConfig(views=4, from_above=True, flip=False, noise_frac=0.0005,
                                registration_frac=0.0005, registration_deg=0.05, stray_frac=0.005),
}


def scanner_preset(name: str, **overrides: Any) -> ScannerConfig:
    """A copy of :data:`SCANNER_PRESETS` ``[name]`` with ``overrides`` (field names of :class:`ScannerConfig`)."""
    if name not in SCANNER_PRESETS:
        raise ParameterError(f"unknown scanner preset {name!r}; expected one of {', '.join(SCANNER_PRESETS)}")
    known = {f.name for f in fields(ScannerConfig)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise ParameterError(f"unknown scanner setting(s) {', '.join(bad)}; expected {', '.join(sorted(known))}")
    return replace(SCANNER_PRESETS[name], **overrides)


@dataclass(frozen=True, eq=False)
class VirtualScan:
    """The result of :func:`virtual_scan`.

    Attributes
    ----------
    points : ndarray (N, 3) float64
        The cloud in the scan frame (output units), xyz only, in a seeded random order.
    view : ndarray (N,) int
        View index of each point; -1 for the stray points uniform in the box.
    stray : ndarray (N,) bool
        The stray points (mixed pixels and uniform points).
    incidence_deg : ndarray (N,) float64
        Incidence angle of each surface return (NaN for stray points).
    pose : ndarray (4, 4)
        Rigid transform from the scaled model (``scale * x``) to the scan frame.
    scale : float
        Output units per model unit.
    diag : float
        The part's bounding-box diagonal in its own (model) frame times ``scale``: ``diag_mm`` when set. The
        lengths of the sensor model are fractions of it (the posed part's axis-aligned box is larger).
    mesh : trimesh.Trimesh
        The ground-truth mesh in the scan frame.
    cameras : ndarray (views, 3)
        Camera centres in the scan frame.
    registration : ndarray (views, 4, 4)
        Rigid registration error applied to each view's points (identity for view 0).
    resolution : int
        Pixels per image side.
    config : ScannerConfig
    seed : int
    """

    points: np.ndarray
    view: np.ndarray
    stray: np.ndarray
    incidence_deg: np.ndarray
    pose: np.ndarray
    scale: float
    diag: float
    mesh: Any
    cameras: np.ndarray
    registration: np.ndarray
    resolution: int
    config: ScannerConfig
    seed: int

    def to_scan_frame(self, points) -> np.ndarray:
        """Model-frame points (model units) in the scan frame: ``pose @ (scale * x)``.

        Shapes: points (M, 3) -> (M, 3)
        """
        return _apply(self.pose, self.scale * np.asarray(points, np.float64))


def part_pose(mesh, seed: int, *, diag_mm: float | None = None, random_pose: bool = True) -> tuple[np.ndarray, float]:
    """The pose and scale :func:`virtual_scan` gives the part for ``seed`` (the same for every other setting).

    Returns ``(pose (4, 4), scale)``: the part's bounding-box centre goes to a translation uniform in
    ``[-diag, diag]^3`` (``diag`` of the scaled part) after a uniformly random rotation; without
    ``random_pose`` the pose is the identity.
    """
    V, _ = _mesh_arrays(mesh)
    lo, hi = V.min(0), V.max(0)
    diag0 = float(np.linalg.norm(hi - lo))
    if not diag0 > 0:
        raise ParameterError("cannot scan a mesh with an empty bounding box")
    scale = 1.0 if diag_mm is None else float(diag_mm) / diag0
    pose = np.eye(4)
    if random_pose:
        from scipy.spatial.transform import Rotation

        rng = _streams(seed)["pose"]
        rot = Rotation.random(random_state=rng).as_matrix()
        t = rng.uniform(-1.0, 1.0, 3) * diag0 * scale
        pose[:3, :3] = rot
        pose[:3, 3] = t - rot @ (scale * (lo + hi) / 2)
    return pose, scale


def virtual_scan(mesh, config: ScannerConfig | None = None, seed: int = 0) -> VirtualScan:
    """Scan a mesh with the virtual sensor of this module.

    Parameters
    ----------
    mesh : trimesh.Trimesh, (vertices (V, 3), faces (F, 3)) or an object with a ``.mesh`` (a Scene)
    config : ScannerConfig, optional
        Default ``ScannerConfig()`` (6 views, the part flipped once, clean, random pose, model units).
    seed : int

    Returns
    -------
    VirtualScan

    Raises
    ------
    ParameterError
        Empty mesh, or no camera sees the part.

    Shapes:
        mesh (V, 3), (F, 3) -> points (N, 3), N about ``config.points / (1 - config.stray_frac)``
    """
    import trimesh

    cfg = config or ScannerConfig()
    if isinstance(seed, bool) or not _is_int(seed) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    V, F = _mesh_arrays(getattr(mesh, "mesh", mesh))
    if len(F) == 0:
        raise ParameterError("cannot scan a mesh without faces")
    pose, scale = part_pose((V, F), seed, diag_mm=cfg.diag_mm, random_pose=cfg.random_pose)
    rng = _streams(seed)
    rot, trans = pose[:3, :3], pose[:3, 3]
    # ray casting in the scaled, centred part frame (small coordinates for open3d's float32)
    centre0 = scale * (V.min(0) + V.max(0)) / 2
    Vp = scale * V - centre0
    to_scan = np.eye(4)
    to_scan[:3, :3], to_scan[:3, 3] = rot, trans + rot @ centre0
    posed = trimesh.Trimesh(_apply(to_scan, Vp), F, process=False)
    diag = float(np.linalg.norm(Vp.max(0) - Vp.min(0)))
    centre = to_scan[:3, 3]  # the part's bounding-box centre in the scan frame
    cams, frames = _rig(cfg, rng["rig"], centre, diag)
    res, shots = _shots(raycasting_scene((Vp, F)), to_scan, cams, frames, cfg)
    reg = _registration_errors(cfg, rng["registration"], centre, diag)
    pts, views, inc = _surface_points(shots, reg, cfg, rng["noise"], cfg.noise_frac * diag)
    n_surface = sum(len(p) for p in pts)
    stray_pts, stray_views = _stray_points(cfg, rng["stray"], shots, reg, posed.bounds, diag, n_surface)
    points = np.concatenate(pts + [stray_pts])
    view = np.concatenate(views + [stray_views]).astype(np.int64)
    stray = np.r_[np.zeros(n_surface, bool), np.ones(len(stray_pts), bool)]
    incidence = np.r_[np.concatenate(inc), np.full(len(stray_pts), np.nan)]
    order = rng["order"].permutation(len(points))
    return VirtualScan(np.ascontiguousarray(points[order]), view[order], stray[order], incidence[order], pose,
                       scale, diag, posed, cams, reg, int(res), cfg, int(seed))


def _shots(scene, to_scan, cams, frames, cfg: ScannerConfig) -> tuple[int, list]:
    """Every view cast at the resolution that gives about ``cfg.points`` points: a probe, then at most two
    corrections by the square root of the count's ratio. Returns (resolution, shots).

    Raises ParameterError when no camera sees the part."""
    half = np.tan(np.arcsin(min(0.5 / cfg.distance, 0.999))) * 1.02

    def cast(res: int) -> list[_Shot]:
        return [_cast_view(scene, to_scan, c, f, res, half, cfg.grazing_deg) for c, f in zip(cams, frames)]

    res = _PROBE
    shots = cast(res)
    for _ in range(2):
        n = sum(int(s.keep.sum()) for s in shots)
        if n == 0:
            raise ParameterError("no camera sees the part (empty scan)")
        if res != _PROBE and abs(n / cfg.points - 1.0) <= _COUNT_TOL:
            break
        new = int(np.clip(round(res * np.sqrt(cfg.points / n)), 1, _MAX_RESOLUTION))
        if new == res and res != _PROBE:
            break
        res, shots = new, cast(new)
    return res, shots


def _surface_points(shots, reg, cfg: ScannerConfig, rng, sigma0: float):
    """The surface points of every shot, range noise ``sigma0`` grown at grazing incidence (at most
    ``noise_gain_max``) along the ray, moved by the view's registration error: per view (points, view index,
    incidence in degrees)."""
    pts, views, inc = [], [], []
    for k, s in enumerate(shots):
        keep = s.keep
        cos = s.cos[keep]
        z = rng.standard_normal(int(keep.sum()))
        t = s.t[keep] + z * sigma0 * np.minimum(1.0 / cos, cfg.noise_gain_max)
        pts.append(_apply(reg[k], s.origin + t[:, None] * s.dirs[keep]))
        views.append(np.full(len(t), k))
        inc.append(np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))))
    return pts, views, inc


# ---------------------------------------------------------------------------------------------
# helpers


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    V, F = (mesh.vertices, mesh.faces) if hasattr(mesh, "faces") else mesh
    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64).reshape(-1, 3)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise ParameterError(f"mesh vertices must be (V, 3) with V > 0, got shape {V.shape}")
    return V, F


def _streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators per purpose, so one setting's draws never shift another's."""
    names = ("pose", "rig", "noise", "registration", "stray", "order")
    children = np.random.SeedSequence(int(seed)).spawn(len(names))
    return {n: np.random.default_rng(c) for n, c in zip(names, children)}


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix about a unit axis."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def _rig(cfg: ScannerConfig, rng: np.random.Generator, centre: np.ndarray, diag: float):
    """Camera centres (K, 3) and frames (K, 3, 3) (columns right, up, forward) in the scan frame."""
    k = cfg.views
    phase = rng.uniform(0.0, 2 * np.pi)
    spin = rng.normal(size=4)  # the hand-held spiral's random rotation (always drawn)
    e = np.radians(cfg.elevation_deg)
    if cfg.from_above or cfg.flip:
        n_up = k if cfg.from_above else (k + 1) // 2
        n_down = k - n_up
        az = np.r_[phase + 2 * np.pi * np.arange(n_up) / n_up,
                   phase + np.pi / max(n_down, 1) + 2 * np.pi * np.arange(n_down) / max(n_down, 1)]
        el = np.r_[np.full(n_up, e), np.full(n_down, -e)]
        dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    else:
        from scipy.spatial.transform import Rotation

        i = np.arange(k) + 0.5
        z = 1.0 - 2.0 * i / k
        a = np.pi * (1.0 + 5 ** 0.5) * i
        spiral = np.stack([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z], 1)
        dirs = spiral @ Rotation.from_quat(spin / np.linalg.norm(spin)).as_matrix().T
    cams = centre + cfg.distance * diag * dirs
    frames = []
    for d in dirs:
        forward = -d
        right = np.cross(forward, [0.0, 0.0, 1.0])
        if np.linalg.norm(right) < 1e-9:  # looking straight down or up
            right = orthonormal_basis(forward)[0]
        right /= np.linalg.norm(right)
        frames.append(np.stack([right, np.cross(right, forward), forward], 1))
    return cams, np.array(frames)


@dataclass(frozen=True, eq=False)
class _Shot:
    """One view's image in the scan frame: camera ``origin`` (3,), unit ray ``dirs`` (P, 3) with P = res * res
    pixels row by row, range ``t`` (P,) (inf: no hit), ``cos`` of the incidence angle (P,), ``hit`` (P,),
    ``keep`` (P,): a hit that is not grazing."""

    origin: np.ndarray
    dirs: np.ndarray
    t: np.ndarray
    cos: np.ndarray
    hit: np.ndarray
    keep: np.ndarray
    res: int


def _cast_view(scene, to_scan: np.ndarray, cam: np.ndarray, frame: np.ndarray, res: int, half: float,
               grazing_deg: float) -> _Shot:
    """Cast one view's pixel rays (first hits only) in the part frame; the result in the scan frame."""
    import open3d as o3d

    s = ((np.arange(res) + 0.5) / res * 2.0 - 1.0) * half
    u, v = np.meshgrid(s, -s)  # row 0 is the top of the image
    d = frame[:, 2] + u.reshape(-1, 1) * frame[:, 0] + v.reshape(-1, 1) * frame[:, 1]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rot, trans = to_scan[:3, :3], to_scan[:3, 3]
    # the rays as open3d receives them (float32) define the returns, so hits lie on the surface exactly
    rays = np.hstack([np.broadcast_to((cam - trans) @ rot, d.shape), d @ rot]).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    rays = rays.astype(np.float64)
    t = ans["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    n = ans["primitive_normals"].numpy().astype(np.float64)
    dirs = rays[:, 3:] / np.linalg.norm(rays[:, 3:], axis=1, keepdims=True)
    t = t * np.linalg.norm(rays[:, 3:], axis=1)
    nn = np.linalg.norm(n, axis=1)
    cos = np.where(hit, np.abs(np.einsum("ij,ij->i", n, dirs)) / np.maximum(nn, 1e-30), 0.0)
    keep = hit & (cos >= np.cos(np.radians(grazing_deg)) - 1e-12)
    return _Shot(_apply(to_scan, rays[0, :3]), dirs @ rot.T, t, cos, hit, keep, res)


def _registration_errors(cfg: ScannerConfig, rng: np.random.Generator, centre: np.ndarray,
                         diag: float) -> np.ndarray:
    """(K, 4, 4) rigid errors about the part's centre; identity for the reference view 0."""
    k = cfg.views
    axes = rng.normal(size=(k, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    moves = rng.normal(size=(k, 3))
    moves /= np.linalg.norm(moves, axis=1, keepdims=True)
    out = np.tile(np.eye(4), (k, 1, 1))
    for i in range(1, k):
        r = _rotation(axes[i], np.radians(cfg.registration_deg))
        out[i, :3, :3] = r
        out[i, :3, 3] = centre - r @ centre + cfg.registration_frac * diag * moves[i]
    return out


def _stray_points(cfg: ScannerConfig, rng: np.random.Generator, shots: list[_Shot], reg: np.ndarray, bounds,
                  diag: float, n_surface: int) -> tuple[np.ndarray, np.ndarray]:
    """Mixed pixels across depth edges and points uniform in the box: (M, 3) points and their views (M,)."""
    n = int(round(cfg.stray_frac * n_surface / (1.0 - cfg.stray_frac)))
    if n == 0:
        return np.empty((0, 3)), np.empty(0, np.int64)
    n_uniform = int(round(cfg.stray_uniform * n))
    pairs = [(k, *_edge_pairs(s, diag)) for k, s in enumerate(shots)]
    total = sum(len(p[1]) for p in pairs)
    n_mixed = n - n_uniform if total else 0
    n_uniform = n - n_mixed
    pts, views = [], []
    if n_mixed:
        pick = np.sort(rng.choice(total, size=n_mixed, replace=n_mixed > total))
        w = rng.random(n_mixed)
        start = 0
        for k, a, b in pairs:
            mine = (pick >= start) & (pick < start + len(a))
            sel, wk = pick[mine] - start, w[mine]
            start += len(a)
            if not len(sel):
                continue
            s = shots[k]
            ia, ib = a[sel], b[sel]
            ta, tb = s.t[ia], s.t[ib]
            near, far = np.minimum(ta, tb), np.maximum(ta, tb)
            far = np.where(np.isfinite(far), far, near + _BACKGROUND * diag)
            d = s.dirs[ia] + s.dirs[ib]
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            pts.append(_apply(reg[k], s.origin + (near + wk * (far - near))[:, None] * d))
            views.append(np.full(len(sel), k))
    lo, hi = np.asarray(bounds[0]), np.asarray(bounds[1])
    pad = _BBOX_MARGIN * (hi - lo)
    pts.append(rng.uniform(lo - pad, hi + pad, (n_uniform, 3)))
    views.append(np.full(n_uniform, -1))
    return np.concatenate(pts), np.concatenate(views).astype(np.int64)


def _edge_pairs(shot: _Shot, diag: float) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel indices (a, b) of neighbouring pixels across a depth edge, at least one of them a hit."""
    res = shot.res
    t = np.where(shot.hit, shot.t, np.inf).reshape(res, res)
    idx = np.arange(res * res).reshape(res, res)
    out_a, out_b = [], []
    for ta, tb, ia, ib in ((t[:, :-1], t[:, 1:], idx[:, :-1], idx[:, 1:]), (t[:-1], t[1:], idx[:-1], idx[1:])):
        near, far = np.minimum(ta, tb), np.maximum(ta, tb)
        with np.errstate(invalid="ignore"):  # inf - inf where both pixels miss
            edge = np.isfinite(near) & (~np.isfinite(far) | (far - near > _EDGE_JUMP * diag))
        out_a.append(ia[edge])
        out_b.append(ib[edge])
    return np.concatenate(out_a), np.concatenate(out_b)
