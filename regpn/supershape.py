"""Supershape (Gielis superformula) geometry: the only implementation of the formulas.

Every function accepts numpy arrays or torch tensors (same names, same semantics); torch in gives torch
out and is differentiable. Conventions follow ``shared/design/SUPERSHAPE.md`` and the reference vectors:

* ``r(t) = (|cos(m t/4)/a|^n2 + |sin(m t/4)/b|^n3)^(-1/n1)``, evaluated in the log domain,
* ``X(θ, φ) = (r1(θ) cosθ · r2(φ) cosφ, r1(θ) sinθ · r2(φ) cosφ, r2(φ) sinφ)``,
* ``F(P) = 1 - |P| / R(P)`` (> 0 inside) and ``d(P) = R(P) - |P|`` with
  ``R(P) = r2(φ) · sqrt(r1(θ)² cos²φ + sin²φ)``, ``θ = atan2(y, x)``, ``φ = atan2(z·r1(θ), ρ)``.

Parameters are ``(..., 10)`` arrays in the order of :data:`regpn.params.PARAM_NAMES`.
"""
from __future__ import annotations

import math
import sys
from functools import lru_cache

import numpy as np

from .params import IDX, SupershapeParams, validate_params


__all__ = [
    "superformula", "log_superformula", "surface_points", "surface_radius", "surface_radius_grad", "inside_outside",
    "radial_distance", "sample_surface", "mesh", "to_manifold", "to_trimesh", "volume", "as_param_array",
]


# ------------------------------------------------------------------------------------------------
# backend helpers
# ------------------------------------------------------------------------------------------------
def _torch():
    """The torch module when something has imported it, else None: a tensor can only exist once torch is
    loaded, so the numpy path never imports torch (csgfit's fits run without it)."""
    return sys.modules.get("torch")


def _is_torch(*xs) -> bool:
    torch = _torch()
    return torch is not None and any(isinstance(x, torch.Tensor) for x in xs)


class _NP:
    """numpy backend with the handful of functions the formulas need."""

    cos, sin, log, exp, sqrt, abs, hypot, arctan2 = (
        np.cos, np.sin, np.log, np.exp, np.sqrt, np.abs, np.hypot, np.arctan2)

    @staticmethod
    def logaddexp(x, y):
        """log(e^x + e^y) as max + log(1 + e^-|x - y|): faster than np.logaddexp (not vectorised) on the
        residuals of the fits, within 2.3e-16 relative; the non-finite cases go through np.logaddexp."""
        x, y = np.broadcast_arrays(x, y)
        if x.ndim == 0:
            return np.logaddexp(x, y)
        with np.errstate(invalid="ignore"):
            out = np.abs(x - y)
            np.negative(out, out=out)
            np.exp(out, out=out)
            out += 1.0
            np.log(out, out=out)
            out += np.maximum(x, y)
        bad = ~np.isfinite(out)
        if bad.any():
            with np.errstate(invalid="ignore"):  # nan in, nan out: as np.logaddexp, without its warning
                out[bad] = np.logaddexp(x[bad], y[bad])
        return out
    stack = staticmethod(lambda xs, axis: np.stack(np.broadcast_arrays(*xs), axis=axis))

    @staticmethod
    def safe_log(x):
        # exact ln 0 = -inf: logaddexp(-inf, B) = B, so m = 0 or cos = 0 give the right limit
        with np.errstate(divide="ignore"):
            return np.log(x)


class _TH:
    """torch backend; logs are clamped at the dtype's tiny so gradients stay finite."""

    @staticmethod
    def cos(x): return _torch().cos(x)
    @staticmethod
    def sin(x): return _torch().sin(x)
    @staticmethod
    def log(x): return _torch().log(x)
    @staticmethod
    def exp(x): return _torch().exp(x)
    @staticmethod
    def sqrt(x): return _torch().sqrt(x)
    @staticmethod
    def abs(x): return _torch().abs(x)
    @staticmethod
    def hypot(x, y): return _torch().hypot(x, y)
    @staticmethod
    def arctan2(y, x): return _torch().atan2(y, x)
    @staticmethod
    def logaddexp(x, y): return _torch().logaddexp(x, y)
    @staticmethod
    def stack(xs, axis): return _torch().stack(_torch().broadcast_tensors(*xs), dim=axis)

    @staticmethod
    def safe_log(x):
        return _torch().log(_torch().clamp(x, min=_torch().finfo(x.dtype).tiny))


def _backend(*xs):
    return _TH if _is_torch(*xs) else _NP


def _coerce(x, like=None, dtype=np.float64):
    """numpy -> ``dtype`` array (float64 unless asked); torch stays torch (numbers follow the tensor's
    dtype/device)."""
    if _is_torch(x):
        return x
    if like is not None and _is_torch(like):
        return _torch().as_tensor(x, dtype=like.dtype, device=like.device)
    return np.asarray(x, dtype=dtype)


def as_param_array(params):
    """Accept a :class:`SupershapeParams`, a sequence, numpy array or tensor; return (..., 10)."""
    if isinstance(params, SupershapeParams):
        return params.as_array()
    if _is_torch(params):
        return params
    return validate_params(params)


def _split(params, like=None):
    p = _coerce(as_param_array(params), like)
    return [p[..., i] for i in range(10)]


# ------------------------------------------------------------------------------------------------
# 2D superformula
# ------------------------------------------------------------------------------------------------
def log_superformula(t, m, n1, n2, n3, a=1.0, b=1.0, *, dtype=np.float64):
    """Natural log of the superformula radius, overflow-free for exponents up to ~1e300 (float64).

    ``dtype``: what numpy inputs are evaluated in (float32: about 3x faster, ~1e-7 relative; torch inputs keep
    theirs).

    Shapes: all arguments broadcast together -> same broadcast shape.
    """
    xp = _backend(t, m, n1, n2, n3, a, b)
    ref = next((v for v in (t, m, n1, n2, n3, a, b) if _is_torch(v)), None)
    t, m, n1, n2, n3, a, b = (_coerce(v, ref, dtype) for v in (t, m, n1, n2, n3, a, b))
    u = m * t / 4.0
    la = xp.safe_log(xp.abs(xp.cos(u))) - xp.log(a)
    lb = xp.safe_log(xp.abs(xp.sin(u))) - xp.log(b)
    return -xp.logaddexp(n2 * la, n3 * lb) / n1


def superformula(t, m, n1, n2, n3, a=1.0, b=1.0):
    """2D superformula radius r(t) (log-domain evaluation).

    Shapes: all arguments broadcast together -> same broadcast shape.
    """
    lr = log_superformula(t, m, n1, n2, n3, a, b)
    return _backend(lr).exp(lr)


def _r1(theta, p):
    return superformula(theta, p[IDX["m"]], p[IDX["n1"]], p[IDX["n2"]], p[IDX["n3"]], p[IDX["a"]], p[IDX["b"]])


def _r2(phi, p):
    return superformula(phi, p[IDX["M"]], p[IDX["N1"]], p[IDX["N2"]], p[IDX["N3"]], p[IDX["a"]], p[IDX["b"]])


# ------------------------------------------------------------------------------------------------
# 3D surface
# ------------------------------------------------------------------------------------------------
def surface_points(theta, phi, params):
    """Surface point X(θ, φ).

    Shapes: theta (...), phi (...), params (10,) or (..., 10) broadcastable -> (..., 3).
    """
    ref = theta if _is_torch(theta) else (phi if _is_torch(phi) else params)
    p = _split(params, ref)
    theta, phi = _coerce(theta, ref), _coerce(phi, ref)
    xp = _backend(theta, phi, p[0])
    r1, r2 = _r1(theta, p), _r2(phi, p)
    cp = xp.cos(phi)
    return xp.stack([r1 * xp.cos(theta) * r2 * cp, r1 * xp.sin(theta) * r2 * cp, r2 * xp.sin(phi)], -1)


def surface_radius(points, params):
    """R(P): distance from the origin to the surface along the ray through P.

    Shapes: points (..., 3), params (10,) or (..., 10) broadcastable to points.shape[:-1] -> (...).
    """
    P = _coerce(points) if not _is_torch(points) else points
    p = _split(params, P)
    xp = _backend(P, p[0])
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    rho = xp.hypot(x, y)  # no division by rho anywhere: poles and the z axis are safe
    theta = xp.arctan2(y, x)
    r1 = _r1(theta, p)
    phi = xp.arctan2(z * r1, rho)
    r2 = _r2(phi, p)
    # r2 * sqrt(r1² cos² + sin²), written with hypot so huge r1 cannot overflow the square
    return r2 * xp.hypot(r1 * xp.cos(phi), xp.sin(phi))


def _log_superformula_grad(t, m, n1, n2, n3, a, b):
    """numpy: (log r(t), d log r / dt, d log r / d(m, n1, n2, n3, a, b) stacked on a last axis of 6)."""
    u = m * t / 4.0
    cu, su = np.cos(u), np.sin(u)
    la = _NP.safe_log(np.abs(cu)) - np.log(a)
    lb = _NP.safe_log(np.abs(su)) - np.log(b)
    A, B = n2 * la, n3 * lb
    S = _NP.logaddexp(A, B)
    L = -S / n1
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        wa, wb = np.exp(A - S), np.exp(B - S)  # the two terms' shares of the sum (0 where a term vanishes)
        ta = np.where(wa > 0, wa * su / cu, 0.0)  # wa tan u: 0 at the zeros of cos u (n2 > 0)
        tb = np.where(wb > 0, wb * cu / su, 0.0)  # wb cot u
        dn2 = np.where(wa > 0, -wa * la / n1, 0.0)
        dn3 = np.where(wb > 0, -wb * lb / n1, 0.0)
    k = (n2 * ta - n3 * tb) / (4.0 * n1)
    dpar = np.stack(np.broadcast_arrays(t * k, -L / n1, dn2, dn3, wa * n2 / (a * n1), wb * n3 / (b * n1)), -1)
    return L, m * k, dpar


def surface_radius_grad(points, params):
    """numpy only: ``(R(P), dR/dP, dR/dparams)``, :func:`surface_radius` with its exact derivatives (the
    chain rule through θ, r1(θ), φ and r2(φ)); ``R`` is the same array :func:`surface_radius` returns.

    On the z axis (ρ = 0) the θ terms, whose product with ρ is finite, are dropped; where a superformula term
    vanishes (cos or sin of m t / 4 is 0) its share and derivatives are 0. The derivatives may be inf or nan
    where the surface has a cusp (exponents below 1) or overflows: callers check.

    Shapes: points (..., 3), params (10,) or (..., 10) -> R (...), dR/dP (..., 3), dR/dparams (..., 10)
    """
    P = np.asarray(points, dtype=np.float64)
    p = _split(params)
    m, n1, n2, n3, M, N1, N2, N3, a, b = p
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    rho = np.hypot(x, y)
    theta = np.arctan2(y, x)
    L1, dL1dt, dL1 = _log_superformula_grad(theta, m, n1, n2, n3, a, b)
    r1 = np.exp(L1)
    phi = np.arctan2(z * r1, rho)
    L2, dL2dphi, dL2 = _log_superformula_grad(phi, M, N1, N2, N3, a, b)
    r2 = np.exp(L2)
    R = r2 * np.hypot(r1 * np.cos(phi), np.sin(phi))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        P2 = np.maximum(rho * rho + z * z, 1e-300)
        w = z * r1
        D = np.maximum(rho * rho + w * w, 1e-300)
        # d log R = alpha dphi + (rho^2 / (r1 |P|^2)) dr1 + d log r2 / d params2, with
        # dphi = (rho dw - w drho) / D, dw = r1 dz + z dr1, H^2 = r1^2 |P|^2 / D
        alpha = dL2dphi + z * rho * (1.0 / r1 - r1) / P2
        beta = alpha * rho * z / D + rho * rho / (r1 * P2)  # d log R / d r1
        d_rho = -alpha * w / D
        d_theta = beta * r1 * dL1dt
        inv_rho = np.where(rho > 0, 1.0 / rho, 0.0)
        gx = d_rho * x * inv_rho - d_theta * y * inv_rho * inv_rho
        gy = d_rho * y * inv_rho + d_theta * x * inv_rho * inv_rho
        gz = alpha * rho * r1 / D
        grad = R[..., None] * np.stack([gx, gy, gz], -1)
        b1 = (beta * r1)[..., None] * dL1  # through r1: m, n1, n2, n3, a, b
        dpar = np.stack(np.broadcast_arrays(b1[..., 0], b1[..., 1], b1[..., 2], b1[..., 3], dL2[..., 0],
                                            dL2[..., 1], dL2[..., 2], dL2[..., 3], b1[..., 4] + dL2[..., 4],
                                            b1[..., 5] + dL2[..., 5]), -1) * R[..., None]
    return R, grad, dpar


def _norm(P):
    xp = _backend(P)
    return xp.hypot(xp.hypot(P[..., 0], P[..., 1]), P[..., 2])


def inside_outside(points, params):
    """Inside-outside function F = 1 - |P| / R(P): > 0 inside, 0 on the surface, < 0 outside.

    Shapes: points (..., 3), params (10,) or (..., 10) broadcastable -> (...).
    """
    P = points if _is_torch(points) else _coerce(points)
    return 1.0 - _norm(P) / surface_radius(P, params)


def radial_distance(points, params):
    """Radial distance d = R(P) - |P| (positive inside; not the Euclidean distance).

    Shapes: points (..., 3), params (10,) or (..., 10) broadcastable -> (...).
    """
    P = points if _is_torch(points) else _coerce(points)
    return surface_radius(P, params) - _norm(P)


# ------------------------------------------------------------------------------------------------
# meshes
# ------------------------------------------------------------------------------------------------
@lru_cache(maxsize=16)
def _grid_faces(n_theta: int, n_phi: int) -> np.ndarray:
    """Faces of the lat-long grid: (n_phi-1) interior rows of n_theta vertices + south + north pole."""
    K, L = n_theta, n_phi - 1
    south, north = K * L, K * L + 1
    k = np.arange(K)
    k1 = (k + 1) % K
    faces = []
    faces.append(np.stack([np.full(K, south), k1, k], 1))  # south fan (row 0)
    for j in range(L - 1):
        a, b = j * K + k, j * K + k1
        c, d = (j + 1) * K + k1, (j + 1) * K + k
        faces.append(np.stack([a, b, c], 1))
        faces.append(np.stack([a, c, d], 1))
    top = (L - 1) * K
    faces.append(np.stack([top + k, top + k1, np.full(K, north)], 1))  # north fan
    out = np.concatenate(faces).astype(np.int64)
    out.setflags(write=False)
    return out


def _grid_angles(n_theta: int, n_phi: int) -> tuple[np.ndarray, np.ndarray]:
    theta = -np.pi + 2.0 * np.pi * np.arange(n_theta) / n_theta
    phi = -np.pi / 2 + np.pi * np.arange(1, n_phi) / n_phi
    return theta, phi


def mesh(params, n_theta: int = 128, n_phi: int = 64):
    """Watertight, outward-oriented triangle mesh of the supershape.

    ``n_theta`` columns (no duplicated seam), ``n_phi - 1`` interior rows and two pole vertices with
    triangle fans. Use n_theta divisible by 8 and n_phi by 4 so box corners/edges lie on vertices.

    Shapes: params (10,) -> vertices (n_theta*(n_phi-1)+2, 3) float64, faces (2*n_theta*(n_phi-1), 3) int64.
    """
    if n_theta < 3 or n_phi < 2:
        raise ValueError(f"mesh resolution too small: n_theta={n_theta} (>= 3), n_phi={n_phi} (>= 2)")
    p = np.asarray(as_param_array(params), dtype=np.float64)
    if p.shape != (10,):
        raise ValueError(f"mesh() takes one parameter vector of shape (10,), got {p.shape}")
    theta, phi = _grid_angles(n_theta, n_phi)
    verts = surface_points(theta[None, :], phi[:, None], p).reshape(-1, 3)
    r2s = float(_r2(np.array(-np.pi / 2), p))
    r2n = float(_r2(np.array(np.pi / 2), p))
    poles = np.array([[0.0, 0.0, -r2s], [0.0, 0.0, r2n]])
    return np.concatenate([verts, poles]), _grid_faces(n_theta, n_phi)


def to_manifold(vertices, faces, *, double: bool = False):
    """The single conversion of a triangle mesh to a ``manifold3d.Manifold``.

    ``double``: keep float64 vertices (``Mesh64``; for exact volumes of evaluation meshes) instead of float32.
    Raises ValueError when manifold3d rejects the mesh (not a closed 2-manifold).
    """
    import manifold3d

    if double:
        mesh = manifold3d.Mesh64(vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
                                 tri_verts=np.ascontiguousarray(faces, dtype=np.uint64))
    else:
        mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
                               tri_verts=np.ascontiguousarray(faces, dtype=np.uint32))
    m = manifold3d.Manifold(mesh)
    status = m.status()
    if status != manifold3d.Error.NoError:
        raise ValueError(f"manifold3d rejected the mesh: {status.name}")
    return m


def to_trimesh(vertices, faces):
    """A ``trimesh.Trimesh`` (no processing, so vertex order is kept)."""
    import trimesh

    return trimesh.Trimesh(vertices=np.asarray(vertices), faces=np.asarray(faces), process=False)


# ------------------------------------------------------------------------------------------------
# area-uniform sampling
# ------------------------------------------------------------------------------------------------
def sample_surface(params, n: int, seed: int = 0, return_normals: bool = False,
                   n_theta: int = 256, n_phi: int = 128):
    """Area-uniform random points exactly on the surface.

    Triangles of a fine parameter grid are drawn with probability proportional to their 3D area; a point
    is placed by barycentric interpolation in (θ, φ) and mapped through X(θ, φ), so it lies on the exact
    surface (not on a chord). Normals are the outward unit normals of the sampled grid triangles.

    Shapes: params (10,) -> points (n, 3) [, normals (n, 3)].
    """
    rng = np.random.default_rng(seed)
    p = np.asarray(as_param_array(params), dtype=np.float64)
    theta, phi = _grid_angles(n_theta, n_phi)
    verts, faces = mesh(p, n_theta, n_phi)
    # parameter-space coordinates of every mesh vertex (poles: φ = ∓π/2, θ taken per triangle below)
    tg = np.concatenate([np.tile(theta, n_phi - 1), [0.0, 0.0]])
    pg = np.concatenate([np.repeat(phi, n_theta), [-np.pi / 2, np.pi / 2]])
    tri = verts[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    cdf = np.cumsum(area)
    fi = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right").clip(0, len(faces) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    f = faces[fi]
    pole = f >= n_theta * (n_phi - 1)
    th = np.where(pole, np.nan, tg[f])
    # unwrap the seam: a triangle joining θ = π - Δ and θ = -π spans more than π
    span = np.nanmax(th, 1, keepdims=True) - np.nanmin(th, 1, keepdims=True)
    th = np.where((span > np.pi) & (th < 0), th + 2 * np.pi, th)
    # a pole vertex has no θ of its own: give it the mean θ of the triangle's other vertices
    th = np.where(pole, np.nanmean(th, 1, keepdims=True), th)
    ph = pg[f]
    t_s = np.sum(w * th, 1)
    p_s = np.sum(w * ph, 1)
    pts = surface_points(t_s, p_s, p)
    if not return_normals:
        return pts
    nrm = cross[fi] / np.maximum(2 * area[fi], 1e-300)[:, None]
    return pts, nrm


# ------------------------------------------------------------------------------------------------
# volume
# ------------------------------------------------------------------------------------------------
def volume(params) -> float:
    """Exact volume V = I1·I2/3 with I1 = ∫ r1² dθ over [-π, π] and I2 = ∫ r2³ cosφ dφ over [-π/2, π/2].

    The 1D integrals are split at the kinks (zeros of cos/sin(m t/4) and the crossings
    |cos/a|^n2 = |sin/b|^n3) and integrated with adaptive Gauss-Kronrod (scipy.integrate.quad).

    Shapes: params (10,) -> float; (B, 10) -> (B,) array.
    """
    p = np.asarray(as_param_array(params), dtype=np.float64)
    if p.ndim == 2:
        return np.array([volume(q) for q in p])
    m, n1, n2, n3, M, N1, N2, N3, a, b = p
    I1 = _profile_integral(m, n1, n2, n3, a, b, power=2, lo=-np.pi, hi=np.pi, weight=None)
    I2 = _profile_integral(M, N1, N2, N3, a, b, power=3, lo=-np.pi / 2, hi=np.pi / 2, weight=np.cos)
    return I1 * I2 / 3.0


def _profile_integral(m, n1, n2, n3, a, b, *, power, lo, hi, weight):
    from scipy.integrate import quad
    from scipy.optimize import brentq

    def f(t):
        v = math.exp(power * float(log_superformula(np.float64(t), m, n1, n2, n3, a, b)))
        return v * weight(t) if weight is not None else v

    # break points: u = m t / 4 = k π/2 (zeros of cos or sin) and the edge crossings in between
    brk = {lo, hi}
    if m > 0:
        kmin, kmax = math.ceil(m * lo / (2 * np.pi)), math.floor(m * hi / (2 * np.pi))
        grid = [2 * np.pi * k / m for k in range(kmin, kmax + 1)]
        brk.update(g for g in grid if lo < g < hi)
        edges = sorted(set([lo, hi] + [2 * np.pi * k / m for k in range(kmin - 1, kmax + 2)]))

        def g(t):
            u = m * t / 4
            c, s = abs(math.cos(u)), abs(math.sin(u))
            return n2 * (math.log(max(c, 1e-300)) - math.log(a)) - n3 * (math.log(max(s, 1e-300)) - math.log(b))

        for t0, t1 in zip(edges[:-1], edges[1:]):
            e0, e1 = t0 + 1e-12 * (t1 - t0), t1 - 1e-12 * (t1 - t0)
            if g(e0) * g(e1) < 0:
                root = brentq(g, e0, e1, xtol=1e-15, rtol=4 * np.finfo(float).eps)
                if lo < root < hi:
                    brk.add(root)
    pts = sorted(brk)
    total = 0.0
    for t0, t1 in zip(pts[:-1], pts[1:]):
        if t1 - t0 <= 0:
            continue
        val, _ = quad(f, t0, t1, epsabs=0.0, epsrel=1.2e-14, limit=400)
        total += val
    return total
