"""Pictures of a fit: the fitted solid shaded, and the scan coloured by its deviation from the fit.

:func:`render_fit` draws two rows of ``views`` panels: on top the fitted solid, ray-cast headless with open3d
(``RaycastingScene``: no GL, no display) and shaded by a headlight, so holes and pockets show; below, the scan
points from the same directions coloured by their signed distance to the fitted surface (blue inside, red
outside, white on it) with a colour bar in the scan's units. matplotlib's Agg backend; clouds are subsampled
for display (seeded). Written atomically; :func:`render_fit_png` gives the same picture as PNG bytes. PNGs carry
no software version, so the same input gives the same bytes.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .._atomic import atomic_save
from ..exceptions import OutputError, ParameterError

__all__ = ["render_fit", "render_fit_png", "render_points", "shaded_image", "IMAGE_FORMATS"]

IMAGE_FORMATS: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".pdf", ".svg")
SCAN_COLOR = "#d62728"
FIT_COLOR = "#2ca02c"
_ELEVATION = 25.0
_FIT_RGB = np.array([0.17, 0.63, 0.17])
_PIXELS = 360
#: PNG text chunks: none (matplotlib's default "Software" names its version; the bytes would follow it).
_PNG_METADATA = {"Software": None}


def render_fit(points: Any, mesh: Any, path: str | os.PathLike, views: int = 3, *, max_points: int = 6000,
               seed: int = 0, title: str | None = None, dpi: int = 100, units: str = "") -> Path:
    """The fitted solid shaded (top row) and the scan coloured by deviation from it (bottom row).

    Parameters
    ----------
    points : array_like (N, 3)
        Scan points.
    mesh : trimesh.Trimesh, CSGTree or Primitive
        Fitted solid. An empty mesh leaves the top row blank and the deviation undefined (grey points).
    path : str or PathLike
        Image file (.png, .jpg, .pdf, .svg).
    views : int
        Number of viewing directions (1..8), azimuths spread over 180 degrees.
    max_points : int
        Display subsample of the scan.
    units : str
        The scan's unit, shown on the colour bar (e.g. "mm").

    Returns
    -------
    Path
    """
    _check_args(path, views)
    return _save(_fit_figure(points, mesh, views, max_points, seed, title, dpi, units), path)


def render_fit_png(points: Any, mesh: Any, views: int = 3, *, max_points: int = 6000, seed: int = 0,
                   title: str | None = None, dpi: int = 100, units: str = "") -> bytes:
    """The picture of :func:`render_fit` as PNG bytes, without a file (the same drawing; the same input
    gives the same bytes)."""
    _check_args(None, views)
    return _png_bytes(_fit_figure(points, mesh, views, max_points, seed, title, dpi, units))


def _fit_figure(points, mesh, views: int, max_points: int, seed: int, title: str | None, dpi: int,
                units: str):
    """The figure of :func:`render_fit`."""
    pts = _cloud(points)
    solid = _as_mesh(mesh)
    rng = np.random.default_rng(seed)
    shown = _subsample(pts, max_points, rng)
    deviation = _signed_deviation(solid, shown)
    lo, hi = _bounds([shown, np.asarray(solid.vertices) if len(solid.faces) else shown])
    from matplotlib import colormaps
    from matplotlib.colors import TwoSlopeNorm

    fig = _figure(views, rows=2, title=title, dpi=dpi)
    # colour range: the 98th percentile of |deviation|, at least 0.1 % of the diagonal (a clean fit stays white)
    floor = 1e-3 * float(np.linalg.norm(hi - lo)) or 1e-12
    limit = max(float(np.percentile(np.abs(deviation), 98)), floor) if np.isfinite(deviation).any() else floor
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-limit, vmax=limit)
    cmap = colormaps["coolwarm"]
    colours = np.where(np.isfinite(deviation)[:, None], cmap(norm(np.nan_to_num(deviation)))[:, :3], 0.6)
    scatter = None
    for i in range(views):
        azim = -60.0 + 180.0 * i / views
        ax = fig.add_subplot(2, views, i + 1)
        ax.imshow(shaded_image(solid, azim, _ELEVATION, lo, hi))
        ax.set_axis_off()
        ax.set_title("fit" if i == 0 else "", fontsize=8, loc="left")
        ax3 = fig.add_subplot(2, views, views + i + 1, projection="3d")
        scatter = ax3.scatter(shown[:, 0], shown[:, 1], shown[:, 2], s=4.0, c=colours, marker=".", linewidths=0,
                              depthshade=False)
        _frame_axes(ax3, lo, hi, azim, dark=True)
        if i == 0:
            ax3.set_title("scan: deviation from the fit", fontsize=8, loc="left")
    if scatter is not None:
        from matplotlib.cm import ScalarMappable

        bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=fig.axes[-1], shrink=0.6, pad=0.02)
        bar.set_label(f"signed distance{f' ({units})' if units else ''}: + outside the fit", fontsize=7)
        bar.ax.tick_params(labelsize=6)
    return fig


def shaded_image(mesh, azim: float, elev: float, lo=None, hi=None, size: int = _PIXELS,
                 face_rgb: np.ndarray | None = None) -> np.ndarray:
    """An RGB image (size, size, 3) in [0, 1] of the mesh ray-cast from the direction (``azim``, ``elev``)
    in degrees, as matplotlib's ``view_init`` names it, framing the box [lo, hi] (default: the mesh's bounds);
    headlight shading on a white background; ``face_rgb`` (F, 3): a colour per face instead of the fit's."""
    import open3d as o3d

    from ..geometry import raycasting_scene

    image = np.ones((size, size, 3))
    if len(mesh.faces) == 0:
        return image
    lo = np.asarray(mesh.bounds[0] if lo is None else lo, float)
    hi = np.asarray(mesh.bounds[1] if hi is None else hi, float)
    centre, radius = 0.5 * (lo + hi), max(0.5 * float(np.linalg.norm(hi - lo)), 1e-12)
    a, e = np.radians(azim), np.radians(elev)
    direction = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    fov = 30.0
    eye = centre + direction * radius / np.sin(np.radians(fov / 2))
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        fov_deg=fov, center=o3d.core.Tensor(centre.astype(np.float32)), eye=o3d.core.Tensor(eye.astype(np.float32)),
        up=o3d.core.Tensor(np.array([0, 0, 1], np.float32)), width_px=size, height_px=size)
    hit = raycasting_scene(mesh).cast_rays(rays)
    t = hit["t_hit"].numpy()
    ok = np.isfinite(t)
    d = rays.numpy()[..., 3:]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    light = np.abs(np.einsum("ijk,ijk->ij", hit["primitive_normals"].numpy(), d))
    rgb = _FIT_RGB if face_rgb is None else np.asarray(face_rgb, float)[hit["primitive_ids"].numpy()[ok].astype(np.int64)]
    image[ok] = (0.25 + 0.75 * light[ok])[:, None] * rgb + 0.08
    return np.clip(image[::-1, ::-1], 0.0, 1.0)  # open3d's pixel rows and columns run opposite to an image's


def render_points(points: Any, path: str | os.PathLike, views: int = 3, *, color: str = SCAN_COLOR,
                  max_points: int = 6000, seed: int = 0, title: str | None = None, dpi: int = 100) -> Path:
    """Draw a plain point cloud from ``views`` azimuths (see :func:`render_fit`)."""
    return _render([(_cloud(points), color, "points")], path, views, max_points, seed, title, dpi)


# ---------------------------------------------------------------------------------------------
# helpers


def _render(layers: Sequence[tuple[np.ndarray, str, str]], path, views: int, max_points: int, seed: int,
            title: str | None, dpi: int) -> Path:
    _check_args(path, views)
    rng = np.random.default_rng(seed)
    shown = [(_subsample(p, max_points, rng), c, label) for p, c, label in layers]
    lo, hi = _bounds([p for p, _, _ in shown])
    fig = _figure(views, rows=1, title=title, dpi=dpi)
    size = 2.0 if max(len(p) for p, _, _ in shown) > 2000 else 4.0
    for i in range(views):
        ax = fig.add_subplot(1, views, i + 1, projection="3d")
        for pts, color, label in shown:
            if len(pts):
                ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=size, c=color, marker=".", linewidths=0,
                           alpha=0.9, label=label, depthshade=False)
        _frame_axes(ax, lo, hi, -60.0 + 180.0 * i / views)
    return _save(fig, path)


def _check_args(path, views) -> None:
    ext = None if path is None else Path(path).suffix.lower()
    if ext is not None and ext not in IMAGE_FORMATS:
        raise OutputError(f"unsupported image extension {ext or '(none)'!r} for {os.fspath(path)!r}; "
                          f"expected one of {', '.join(IMAGE_FORMATS)}")
    if not (isinstance(views, (int, np.integer)) and 1 <= views <= 8):
        raise ParameterError(f"views must be an integer in [1, 8], got {views!r}")


def _figure(views: int, *, rows: int, title: str | None, dpi: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.0 * views, 4.2 * rows), dpi=dpi)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.0, right=0.93 if rows > 1 else 1.0, bottom=0.0, top=0.93 if title else 1.0,
                        wspace=0.0, hspace=0.05)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _bounds(clouds) -> tuple[np.ndarray, np.ndarray]:
    pts = np.concatenate([p for p in clouds if len(p)] or [np.zeros((1, 3))])
    return pts.min(0), pts.max(0)


def _frame_axes(ax, lo, hi, azim: float, dark: bool = False) -> None:
    """Equal axes around [lo, hi] seen from ``azim``; ``dark`` panes for the deviation colours, whose
    near-zero white would vanish on white."""
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-12)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))  # equal axes
    ax.view_init(elev=_ELEVATION, azim=azim)
    ax.tick_params(labelsize=5, pad=0)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        if dark:
            axis.pane.set_facecolor((0.32, 0.32, 0.34, 1.0))
            axis._axinfo["grid"]["color"] = (0.5, 0.5, 0.5, 0.6)
        else:
            axis.pane.set_alpha(0.0)


def _save(fig, path) -> Path:
    fmt = Path(path).suffix.lower().lstrip(".").replace("jpg", "jpeg")

    def write(tmp: str) -> None:
        fig.savefig(tmp, format=fmt, **({"metadata": _PNG_METADATA} if fmt == "png" else {}))

    return atomic_save(path, write)


def _png_bytes(fig) -> bytes:
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata=_PNG_METADATA)
    return buffer.getvalue()


def _signed_deviation(mesh, points: np.ndarray) -> np.ndarray:
    """Signed distance of each point to the mesh surface, > 0 outside (NaN for an empty mesh)."""
    import open3d as o3d

    from ..geometry import raycasting_scene

    if len(mesh.faces) == 0:
        return np.full(len(points), np.nan)
    query = o3d.core.Tensor(np.ascontiguousarray(points, np.float32))
    return raycasting_scene(mesh).compute_signed_distance(query).numpy().astype(np.float64)


def _cloud(points: Any) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"points must have shape (N, 3), got {p.shape}")
    return p[np.all(np.isfinite(p), axis=1)]


def _subsample(p: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    if len(p) <= k:
        return p
    return p[np.sort(rng.choice(len(p), size=k, replace=False))]


def _as_mesh(mesh: Any):
    import trimesh

    from ..csg.evaluate import mesh_of
    from ..csg.tree import CSGTree
    from ..csg.primitives import Primitive

    if isinstance(mesh, CSGTree):
        mesh = mesh_of(mesh, n_theta=64, n_phi=32)
    elif isinstance(mesh, Primitive):
        mesh = mesh.to_trimesh(64, 32)
    if not isinstance(mesh, trimesh.Trimesh):
        raise ParameterError(f"mesh must be a trimesh.Trimesh, CSGTree or Primitive, got {type(mesh).__name__}")
    return mesh
