"""A depth camera: what an RGB-D sensor returns when it looks at a part from one side.

    >>> from csgfit.synthetic.depth_camera import DEPTH_CAMERA_PRESETS, depth_capture
    >>> cap = depth_capture(mesh, DEPTH_CAMERA_PRESETS["depth_camera"], seed=0)   # metres, camera frame

The virtual scanner of :mod:`csgfit.synthetic.scanner` models a structured-light scanner: several views, noise
along the normal, stray points. A depth camera differs in what it gets wrong, and each effect below is one
that real captures show:

* a pinhole camera (640 x 480, focal length in pixels), the part 0.4-1.5 m away, points in the camera's frame
  (x right, y down, z forward), metres; one view, or a second from the opposite side (``views=2``);
* noise along the ray growing with the square of the range (stereo depth: sigma = ``noise_at_1m`` z^2),
  averaged over ``frames``;
* quantised depth: disparity steps give depth layers ``quant_at_1m`` z^2 apart, and the stored depth is
  rounded to ``depth_unit``;
* low-frequency range waves (a smooth error over the image of amplitude ``wave_at_1m`` z^2);
* silhouettes smeared: pixels next to a depth edge return a depth between the part and the background
  (``flying``) or nothing;
* dropouts at grazing angles (rising from ``grazing_deg``) and on dark surfaces (a share of random patches);
* optionally the support plane the part stands on, and a neighbour's remnant beside it.

:func:`capture_statistics` measures the same quantities on any capture (real or simulated), so the model can be
held to the real ones (``benchmarks/captures.py`` prints both).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..exceptions import ParameterError

__all__ = ["DepthCameraConfig", "DepthCapture", "DEPTH_CAMERA_PRESETS", "depth_camera_preset", "depth_capture",
           "capture_statistics"]


@dataclass(frozen=True)
class DepthCameraConfig:
    """Settings of :func:`depth_capture` (lengths in metres unless said otherwise). The defaults are a
    Kinect-class camera, one frame: on a carton 0.77 m away its noise (0.6 mm) and depth layers (2 mm) are
    what a real capture of that kind shows (``benchmarks/captures.py`` compares them).

    size : the part's bounding-box diagonal; range_m : distance from the camera to the part's centre;
    elevation_deg : the camera's height above the support plane, as an angle seen from the part;
    views : 1, or 2 (a second camera on the opposite side, the clouds merged in the first camera's frame).
    """

    width: int = 640
    height: int = 480
    focal_px: float = 615.0
    size: float = 0.25
    range_m: float = 0.6
    elevation_deg: float = 30.0
    views: int = 1
    noise_at_1m: float = 0.001
    frames: int = 1
    quant_at_1m: float = 0.0034
    depth_unit: float = 0.001
    wave_at_1m: float = 0.0015
    wave_px: float = 160.0
    flying: float = 0.5
    edge_px: int = 1
    grazing_deg: float = 75.0
    dark_frac: float = 0.02
    support: bool = True
    support_margin: float = 0.08
    remnant: bool = False
    upright: bool = True


DEPTH_CAMERA_PRESETS: dict[str, DepthCameraConfig] = {
    "depth_camera": DepthCameraConfig(),
    "depth_camera_2": DepthCameraConfig(views=2),
}


def depth_camera_preset(name: str, **overrides: Any) -> DepthCameraConfig:
    """A copy of :data:`DEPTH_CAMERA_PRESETS` ``[name]`` with ``overrides`` (field names of the config)."""
    if name not in DEPTH_CAMERA_PRESETS:
        raise ParameterError(f"unknown depth camera preset {name!r}; expected one of {', '.join(DEPTH_CAMERA_PRESETS)}")
    bad = sorted(set(overrides) - set(DepthCameraConfig.__dataclass_fields__))
    if bad:
        raise ParameterError(f"unknown depth camera setting(s): {', '.join(bad)}")
    return replace(DEPTH_CAMERA_PRESETS[name], **overrides)


@dataclass(frozen=True, eq=False)
class DepthCapture:
    """A simulated capture: ``points`` (N, 3) in the first camera's frame (metres); ``on_part`` (N,) True where
    the point's ray hit the part (False: support plane, remnant, flying pixel); ``part_mesh`` the part as posed in
    that frame; ``scale`` the model-units-to-metres factor; ``config``, ``seed``."""

    points: np.ndarray
    on_part: np.ndarray
    part_mesh: Any
    scale: float
    config: DepthCameraConfig
    seed: int


def depth_capture(mesh, config: DepthCameraConfig | None = None, seed: int = 0) -> DepthCapture:
    """Capture a mesh (any units; scaled to ``config.size``) with the depth camera. Deterministic in ``seed``.

    Raises ParameterError for an empty mesh, a bad setting, or a view that sees nothing of the part.
    """
    import trimesh

    cfg = config or DepthCameraConfig()
    _check(cfg, seed)
    m = getattr(mesh, "mesh", mesh)
    V, F = (np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)) if hasattr(m, "vertices") else \
        (np.asarray(m[0], float), np.asarray(m[1], np.int64))
    if len(F) == 0:
        raise ParameterError("cannot capture a mesh without faces")
    rng = np.random.default_rng(seed)
    scale = cfg.size / float(np.linalg.norm(V.max(0) - V.min(0)))
    part = _posed_part(V * scale, F, rng, cfg.upright)
    scene_meshes = [part]
    floor_z = float(part.bounds[0, 2])
    if cfg.support:
        half = float(np.max(part.bounds[1, :2] - part.bounds[0, :2])) / 2 + cfg.support_margin * cfg.size
        scene_meshes.append(_plane_patch(part.bounds, floor_z, half))
    if cfg.remnant:
        scene_meshes.append(_remnant(part.bounds, rng, cfg.size))
    cams = _cameras(cfg, rng)
    pts_all, on_all = [], []
    for k, cam in enumerate(cams):
        pts, on = _view(scene_meshes, cam, cfg, np.random.default_rng([seed, k]))
        pts_all.append((pts - cams[0][:3, 3]) @ cams[0][:3, :3])  # world -> the first camera's frame
        on_all.append(on)
    points = np.concatenate(pts_all)
    on_part = np.concatenate(on_all)
    if not on_part.any():
        raise ParameterError("the depth camera sees nothing of the part")
    world_to_cam = np.eye(4)
    world_to_cam[:3, :3] = cams[0][:3, :3].T
    world_to_cam[:3, 3] = -cams[0][:3, :3].T @ cams[0][:3, 3]
    posed = trimesh.Trimesh(part.vertices, part.faces, process=False)
    posed.apply_transform(world_to_cam)
    return DepthCapture(np.ascontiguousarray(points), on_part, posed, float(scale), cfg, int(seed))


def _check(cfg: DepthCameraConfig, seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    if cfg.views not in (1, 2):
        raise ParameterError(f"views must be 1 or 2, got {cfg.views!r}")
    for name in ("width", "height", "focal_px", "size", "range_m", "frames"):
        if not getattr(cfg, name) > 0:
            raise ParameterError(f"depth camera {name} must be > 0, got {getattr(cfg, name)!r}")
    if cfg.range_m <= cfg.size:
        raise ParameterError(f"the camera ({cfg.range_m} m) must stand farther away than the part is large "
                             f"({cfg.size} m)")


def _posed_part(V: np.ndarray, F: np.ndarray, rng: np.random.Generator, upright: bool):
    """The part centred over the origin, standing on z = 0 (world z up), turned by a random angle about z
    (and, unless ``upright``, by a random rotation)."""
    import trimesh
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_euler("z", rng.uniform(0, 360), degrees=True).as_matrix() if upright else \
        Rotation.random(random_state=int(rng.integers(2 ** 31))).as_matrix()
    P = (V - (V.min(0) + V.max(0)) / 2) @ rot.T
    P[:, 2] -= P[:, 2].min()
    return trimesh.Trimesh(P, F, process=False)


def _plane_patch(bounds: np.ndarray, z: float, half: float):
    import trimesh

    c = (bounds[0, :2] + bounds[1, :2]) / 2
    corners = np.array([[c[0] - half, c[1] - half, z], [c[0] + half, c[1] - half, z], [c[0] + half, c[1] + half, z],
                        [c[0] - half, c[1] + half, z]])
    return trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)


def _remnant(bounds: np.ndarray, rng: np.random.Generator, size: float):
    """A box beside the part, partly out of the picture: what a neighbouring object leaves in a capture."""
    import trimesh

    side = rng.choice([-1.0, 1.0])
    ext = rng.uniform(0.3, 0.6, 3) * size
    box = trimesh.creation.box(extents=ext)
    box.apply_translation([side * (bounds[1, 0] - bounds[0, 0] + ext[0]) * 0.6, 0.0, ext[2] / 2 + bounds[0, 2]])
    return box


def _cameras(cfg: DepthCameraConfig, rng: np.random.Generator) -> list[np.ndarray]:
    """Camera poses (4x4, columns: x right, y down, z forward, position) looking at the part's middle."""
    target = np.array([0.0, 0.0, cfg.size * 0.3])
    az0 = rng.uniform(0, 2 * np.pi)
    poses = []
    for k in range(cfg.views):
        az = az0 + np.pi * k
        el = np.radians(cfg.elevation_deg + rng.uniform(-5, 5))
        pos = target + cfg.range_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        z = (target - pos) / np.linalg.norm(target - pos)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], axis=1)
        T[:3, 3] = pos
        poses.append(T)
    return poses


def _view(meshes: list, cam: np.ndarray, cfg: DepthCameraConfig, rng: np.random.Generator):
    """One depth image as points in the world: ray cast, then the sensor's errors. Returns points and on-part."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.core.Tensor(np.asarray(m.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(m.faces, np.uint32)))
    W, H, f = cfg.width, cfg.height, cfg.focal_px
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    ray_cam = np.stack([(u - W / 2) / f, (v - H / 2) / f, np.ones_like(u)], axis=-1).reshape(-1, 3)
    R, pos = cam[:3, :3], cam[:3, 3]
    dirs = ray_cam @ R.T
    rays = np.hstack([np.broadcast_to(pos, dirs.shape), dirs]).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    t = ans["t_hit"].numpy().astype(np.float64)  # along the un-normalised ray: t is the depth z
    gid = ans["geometry_ids"].numpy().astype(np.int64)
    nrm = ans["primitive_normals"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    z = np.where(hit, t, np.inf).reshape(H, W)
    cosang = np.abs(np.einsum("ij,ij->i", nrm, dirs / np.linalg.norm(dirs, axis=1, keepdims=True))).reshape(H, W)
    keep = hit.reshape(H, W) & _survives(cosang, cfg, rng)
    z_meas = _measured_depth(z, cfg, rng)
    z_meas, keep, fly = _smear_edges(z, z_meas, keep, cfg, rng)
    on = (gid.reshape(H, W) == 0) & keep & ~fly
    sel = keep.reshape(-1)
    pts_cam = ray_cam[sel] * z_meas.reshape(-1, 1)[sel]
    return pts_cam @ R.T + pos, on.reshape(-1)[sel]


def _survives(cosang: np.ndarray, cfg: DepthCameraConfig, rng: np.random.Generator) -> np.ndarray:
    """Grazing pixels drop out with a chance rising from ``grazing_deg`` to 90 degrees; dark patches too."""
    ang = np.degrees(np.arccos(np.clip(cosang, 0, 1)))
    p_drop = np.clip((ang - cfg.grazing_deg) / max(90.0 - cfg.grazing_deg, 1e-6), 0, 1)
    keep = rng.random(ang.shape) >= p_drop
    if cfg.dark_frac > 0:  # low-frequency mask: a few dark blobs return nothing
        blobs = _smooth_noise(ang.shape, 40.0, rng)
        keep &= blobs < np.quantile(blobs, 1 - cfg.dark_frac)
    return keep


def _measured_depth(z: np.ndarray, cfg: DepthCameraConfig, rng: np.random.Generator) -> np.ndarray:
    """True depth -> measured: waves, axial noise (averaged over frames), disparity layers, depth unit."""
    zz = np.where(np.isfinite(z), z, 0.0)
    wave = _smooth_noise(z.shape, cfg.wave_px, rng)
    wave = wave / max(np.abs(wave).max(), 1e-12)
    out = zz + cfg.wave_at_1m * zz ** 2 * wave
    out = out + rng.normal(size=z.shape) * cfg.noise_at_1m * zz ** 2 / np.sqrt(cfg.frames)
    if cfg.quant_at_1m > 0:  # disparity d ~ 1 / z in steps: z = 1 / (round(k / z) / k), layers q z^2 apart
        k = 1.0 / cfg.quant_at_1m
        out = np.where(out > 0, 1.0 / (np.round(k / np.maximum(out, 1e-9)) / k), out)
    if cfg.depth_unit > 0:
        out = np.round(out / cfg.depth_unit) * cfg.depth_unit
    return out


def _smear_edges(z, z_meas, keep, cfg: DepthCameraConfig, rng: np.random.Generator):
    """Pixels within ``edge_px`` of a depth jump: a ``flying`` share returns a depth between the two sides,
    the others nothing. Returns the depths, the kept pixels and the flying ones."""
    from scipy import ndimage

    zf = np.where(np.isfinite(z), z, 1e3)
    size = 2 * cfg.edge_px + 1
    near, far = ndimage.minimum_filter(zf, size=size), ndimage.maximum_filter(zf, size=size)
    jump = (far - near) > 0.02 * np.maximum(near, 1e-3) * 5  # a step of > 10 % of the range
    edge = jump & np.isfinite(z)
    fly = edge & (rng.random(z.shape) < cfg.flying) & (far < 1e3)
    mix = rng.uniform(0.1, 0.9, z.shape)
    z_out = np.where(fly, near + mix * (far - near), z_meas)
    keep = np.where(edge, fly, keep)
    return z_out, keep, fly


def _smooth_noise(shape, scale_px: float, rng: np.random.Generator) -> np.ndarray:
    from scipy import ndimage

    return ndimage.gaussian_filter(rng.normal(size=shape), sigma=max(scale_px / 4, 1.0), mode="reflect")


def capture_statistics(points: np.ndarray, view_dir: np.ndarray | None = None) -> dict:
    """What a capture looks like, in its own units: points, spacing (median nearest-neighbour distance), noise
    across the surface (RMS of local plane fits, 30 neighbours), the depth layer step (the most common gap
    between distinct depths along ``view_dir``, default the camera's z), and the share of points in depth layers
    (points sharing their depth with 5 or more others)."""
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    nn = np.asarray(pc.compute_nearest_neighbor_distance())
    tree = o3d.geometry.KDTreeFlann(pc)
    rng = np.random.default_rng(0)
    sample = rng.choice(len(p), size=min(2000, len(p)), replace=False)
    rms = []
    for i in sample:
        _, idx, _ = tree.search_knn_vector_3d(p[i], 30)
        q = p[np.asarray(idx)] - p[np.asarray(idx)].mean(0)
        rms.append(np.linalg.svd(q, compute_uv=False)[-1] / np.sqrt(len(q)))
    d = p @ (np.asarray(view_dir, float) if view_dir is not None else np.array([0.0, 0.0, 1.0]))
    vals, counts = np.unique(np.round(d, 6), return_counts=True)
    gaps = np.diff(vals)
    gaps = gaps[gaps > 0]
    step = float(np.median(gaps)) if len(gaps) else 0.0
    return {"points": int(len(p)), "spacing": float(np.median(nn)), "noise": float(np.median(rms)),
            "layer_step": step, "layered": float(counts[counts >= 6].sum() / len(p)),
            "extent": (p.max(0) - p.min(0)).tolist(), "range": float(np.median(d))}
