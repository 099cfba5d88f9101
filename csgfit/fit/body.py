"""One free-form body for a part that the segmentation cut into many faces (a hex nut's six flats, a star's
twenty facets): the "one supershape" hypothesis beside the "k boxes and cylinders" one.

The body's points are those of the part's outline: every segment except the holes (concave cylinders, cones
and tori going at least half way round, concave spheres); where the part has bosses (convex cylinders), the
outline without them is a second body (:func:`without_bosses`). They are fitted in the part's extrusion frame --
local z along the direction that the most normals are parallel or perpendicular to (a dome: the axis its
normal lines meet), as the body regressor (``parts`` weights) was trained -- from that regressor's top m values,
the rounded-box template and *symmetry starts*: the dominant harmonic of the side points' radius around the axis
counts the sides, points, lobes or teeth (which least squares cannot find by itself) and gives their phase for
every m tried. A body with flat caps is offered once more with an exact prism profile (:func:`flat_capped`).
The assembly then decides between these candidates and the per-face ones by its objective (label error + size
penalty): a body is kept only where it explains the scan at least as well at fewer primitives. A body that is
only a box, a cylinder or a sphere (:func:`is_template_like`) is not offered: the exact kinds describe those.
"""
from __future__ import annotations

import numpy as np

from regpn.params import TEMPLATES

from ..geometry import frame_from_two
from ..notes import error_cause, fit_warning
from .normalize import normalize_cluster, pca_frame
from .supershape_fit import (REGRESSOR_ERRORS, FitResult, FitSettings, Start, clip_prediction, fit_primitive,
                             primitive_fit)

__all__ = ["body_indices", "without_bosses", "orthogonal_planes_only", "flat_capped", "extrusion_frame", "section_centre", "radius_profile",
           "harmonic_phase", "symmetry_count", "dominant_harmonic", "fit_body", "is_template_like", "BODY_STARTS"]

_ALIGNED = np.cos(np.radians(10.0))  # |n . a| above: a cap normal
_ACROSS = np.sin(np.radians(10.0))  # |n . a| below: a side normal
_MIN_HARMONIC, _MAX_HARMONIC = 3, 64  # sprockets, knurls and splines have 20-40 teeth; 360 bins resolve 64
_PRISM_SHARE = 0.8  # below this share of aligned / across normals the axis is sought as a revolution axis
_FLAT_PROFILE = 100.0  # a prism's profile exponents (the refinement's bound)
_SAME_DIRECTION, _PERPENDICULAR = np.cos(np.radians(5.0)), np.sin(np.radians(5.0))  # orthogonal_planes_only


def _is_hole(s) -> bool:
    """A concave cylinder, cone or torus going at least half way round its axis, or a concave sphere."""
    if s.convex or s.kind in ("plane", "free"):
        return False
    return s.kind == "sphere" or float(getattr(s.params, "arc_coverage", 1.0)) >= 0.5


def body_indices(segments) -> np.ndarray:
    """Point indices of every segment but the holes: concave cylinders, cones and tori that go at least half
    way round their axis (bores, holes, countersinks, grooves) and concave spheres. A concave arc that does not
    (a tooth root, a star's valley, a fillet) is part of the outline; planes and free pieces always count."""
    keep = [np.asarray(s.indices) for s in segments if not _is_hole(s)]
    return np.unique(np.concatenate(keep)) if keep else np.zeros(0, dtype=np.int64)


def orthogonal_planes_only(segments, indices) -> bool:
    """True when the outline ``indices`` (from :func:`body_indices` or :func:`without_bosses`) is made of plane
    segments only, whose normals take at most three mutually perpendicular directions (within 5 degrees): a box
    or a union of boxes, whose one-supershape body would be a box (not offered, :func:`is_template_like`) or
    a poor stand-in for the boxes. The body fit is then skipped. A segment belongs to the outline when most of
    its points are in ``indices``; a free piece, an arc or a slanted face keeps the body hypothesis."""
    members = np.zeros(max((int(np.max(s.indices)) + 1 for s in segments if len(s.indices)), default=0), bool)
    idx = np.asarray(indices, dtype=np.int64)
    members[idx[idx < len(members)]] = True
    directions: list[np.ndarray] = []
    for s in segments:
        if len(s.indices) == 0 or np.mean(members[np.asarray(s.indices)]) < 0.5:
            continue
        if s.kind != "plane":
            return False
        n = np.asarray(s.params.normal, float)
        if not any(abs(float(n @ d)) > _SAME_DIRECTION for d in directions):
            directions.append(n)
    if not directions or len(directions) > 3:
        return False
    return all(abs(float(a @ b)) < _PERPENDICULAR for i, a in enumerate(directions) for b in directions[i + 1:])


def without_bosses(points, segments, indices) -> np.ndarray | None:
    """The body's points (``indices``, from :func:`body_indices`) without its bosses: convex cylinders going at
    least three quarters round, and the plane pieces across their axis that lie within their radius (their
    caps). None when the body has no boss. A knob's star is then one supershape and its boss a cylinder.

    Shapes: points (N, 3), indices (K,) -> (K',) or None
    """
    P = np.asarray(points, float)
    bosses = [s for s in segments if s.kind == "cylinder" and s.convex
              and float(getattr(s.params, "arc_coverage", 0.0)) >= 0.75]
    if not bosses:
        return None
    drop = [np.asarray(s.indices) for s in bosses]
    for s in segments:
        if s.kind != "plane":
            continue
        q = P[np.asarray(s.indices)]
        for b in bosses:
            a, c, r = b.params.axis, b.params.point_on_axis, b.params.radius
            if abs(float(s.params.normal @ a)) < _ALIGNED:
                continue
            d = q - c
            off = np.linalg.norm(d - np.outer(d @ a, a), axis=1)
            if np.mean(off <= 1.02 * r) >= 0.95:
                drop.append(np.asarray(s.indices))
                break
    keep = np.setdiff1d(np.asarray(indices), np.concatenate(drop))
    return keep if len(keep) < len(indices) else None


def extrusion_frame(points, normals) -> tuple[np.ndarray, float]:
    """(frame (3, 3) with z the extrusion axis, share of normals parallel or perpendicular to it).

    Candidate axes: the PCA axes and the dominant normal directions; the one most normals are aligned with or
    across wins. When that is under 80 % of them (a dome, not a prism) and the normal lines meet one line (a
    surface of revolution), that line's direction is the axis. x, y: the PCA of the points projected across it.
    """
    p, n = np.asarray(points, float), np.asarray(normals, float)
    frame = pca_frame(p)
    _, v = np.linalg.eigh(n.T @ n)
    axes = [frame[:, k] for k in range(3)] + [v[:, k] for k in range(3)]
    scores = []
    for a in axes:
        c = np.abs(n @ a)
        scores.append(float(np.mean((c > _ALIGNED) | (c < _ACROSS))))
    best = int(np.argmax(scores))
    a = axes[best] / np.linalg.norm(axes[best])
    if scores[best] < _PRISM_SHARE:  # not prism-like: a dome or another surface of revolution?
        axis = _revolution_axis(p, n)
        if axis is not None:
            a = axis
    flat = p - np.outer(p @ a, a)
    x = pca_frame(flat)[:, 0]
    x = x - (x @ a) * a
    if np.linalg.norm(x) < 1e-9:
        x = frame_from_two(a, np.eye(3)[int(np.argmin(np.abs(a)))])[:, 1]
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(a, x), a], 1), scores[best]


def section_centre(points, normals, frame) -> np.ndarray:
    """The body's axis point: in the section plane the centroid of the side points (the centre of any m-fold
    symmetric outline, m >= 2, also of an odd one, whose bounding box is off centre by up to a tenth of its
    radius), along the axis the middle of the extent. World coordinates.

    Shapes: points (N, 3), normals (N, 3), frame (3, 3) -> (3,)
    """
    p, n = np.asarray(points, float), np.asarray(normals, float)
    q = p @ frame
    side = np.abs(n @ frame[:, 2]) < 0.5
    c = 0.5 * (q.min(0) + q.max(0))
    if side.sum() >= 30:
        c[:2] = q[side, :2].mean(0)
    return frame @ c


def radius_profile(points, normals, frame, bins: int = 360) -> np.ndarray | None:
    """The side points' mean radius about the frame's z axis through :func:`section_centre`, in ``bins`` equal
    angle bins from θ = -π, empty bins interpolated; None when fewer than 30 side points or more than a fifth of
    the bins are empty.

    Shapes: points (N, 3), normals (N, 3), frame (3, 3) -> (bins,)
    """
    p, n = np.asarray(points, float), np.asarray(normals, float)
    side = np.abs(n @ frame[:, 2]) < 0.5
    if side.sum() < 30:
        return None
    q = (p[side] - section_centre(p, n, frame)) @ frame
    theta, r = np.arctan2(q[:, 1], q[:, 0]), np.hypot(q[:, 0], q[:, 1])
    idx = ((theta + np.pi) / (2 * np.pi) * bins).astype(int) % bins
    count = np.bincount(idx, minlength=bins)
    prof = np.bincount(idx, weights=r, minlength=bins) / np.maximum(count, 1)
    if (count == 0).mean() > 0.2:
        return None
    return np.where(count > 0, prof, np.interp(np.arange(bins), np.flatnonzero(count), prof[count > 0]))


def harmonic_phase(profile: np.ndarray, k: int) -> float:
    """Angle in [0, 2π/k) of the first maximum of the profile's k-th harmonic (θ measured as in
    :func:`radius_profile`)."""
    c = np.fft.rfft(profile - profile.mean())[int(k)]
    phase = -float(np.angle(c)) / k - np.pi  # first maximum of cos(k (θ - phase)), θ from -π
    return phase % (2 * np.pi / k)


def _revolution_axis(points, normals) -> np.ndarray | None:
    """The axis that the normal lines meet (:func:`csgfit.segmentation.shapes.revolution_axis`) when they meet
    one within 1 % of the size (RMS), else None. Deterministic subset of at most 4,000 points."""
    from ..segmentation.shapes import revolution_axis

    idx = np.linspace(0, len(points) - 1, min(len(points), 4000)).astype(int)
    c = points[idx].mean(0)
    a, _, val = revolution_axis((points[idx] - c)[None], normals[idx][None])
    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    rms = float(np.sqrt(max(float(val[0]), 0.0) / len(idx)))
    return a[0] / np.linalg.norm(a[0]) if rms <= 0.01 * diag else None


def symmetry_count(points, normals, frame) -> tuple[int, float, float]:
    """(m, phase, strength): the dominant harmonic k in [3, 64] of the side points' radius r(θ) about the frame's
    z axis (:func:`radius_profile`), the angle of its first maximum, and its amplitude over the mean radius.
    m = 0 when no harmonic stands out (a round body)."""
    return dominant_harmonic(radius_profile(points, normals, frame))


def dominant_harmonic(filled: np.ndarray | None) -> tuple[int, float, float]:
    """:func:`symmetry_count` of a :func:`radius_profile` (None: no profile)."""
    if filled is None:
        return 0, 0.0, 0.0
    spectrum = np.fft.rfft(filled - filled.mean()) / len(filled)
    mags = np.abs(spectrum[_MIN_HARMONIC:_MAX_HARMONIC + 1])
    k = int(np.argmax(mags)) + _MIN_HARMONIC
    strength = 2.0 * float(mags[k - _MIN_HARMONIC]) / max(float(filled.mean()), 1e-12)
    rest = np.delete(mags, k - _MIN_HARMONIC)
    if strength < 0.005 or mags.max() < 3.0 * np.median(rest):
        return 0, 0.0, strength
    return k, harmonic_phase(filled, k), strength


def is_template_like(prim) -> bool:
    """True when a fitted body is what an exact candidate already is: a box (a sharp square section on a prism
    profile), a cylinder (a circle on a prism profile) or a sphere / ellipsoid (a circle on a dome profile). The
    exact kind is then the better answer (parametric, analytic in CAD), so the body is not offered."""
    from ..report.describe import profile_kind, section_kind
    from ..csg.primitives import exact_kind

    if exact_kind(prim) is not None:
        return True
    kind, count, _, _ = section_kind(prim.shape)
    profile = profile_kind(prim.shape)
    return (kind == "polygon" and count == 4 and profile == "prism") or (kind == "circle" and profile != "rounded")


#: Body starts (``fit.body_starts``): the body regressor's m values, the measured harmonic, the rounded box.
BODY_STARTS = ("regressor", "symmetry", "rounded_box")
#: Starts that go on to the whole refinement budget after the first third of it (fit_primitive's screening).
_SCREEN_KEEP = 4
#: The body regressor's top 3 m values are tried down to this probability (a near-round 12-gon may rank 12 third).
_MIN_PROBABILITY = 0.005


def fit_body(points, normals, *, body_regressor=None, starts=BODY_STARTS, seed: int = 0,
             noise: float | None = None, max_points: int = 256, max_nfev: int = 60, exponent_max: float = 100.0,
             regressor_points: int = 512) -> tuple[FitResult | None, dict]:
    """The best single free-form supershape for a part's outward points (see the module docstring) and what
    decided it: ``{"start": winning start, "m": its m, "m_from": who proposed that m ("regressor": the body
    regressor, "symmetry": the harmonic; empty when a template won), "symmetry_m": the harmonic's m (0: none
    stands out), "regressor_m": the body regressor's top m values, "regressor_p": their probabilities}``;
    (None, {}) when there are too few points.

    body_regressor : a :class:`regpn.predict.Regressor` of the ``parts`` preset (the body frame: turned about z,
        per-axis extent 1), or None; its top 3 m values (probability >= 0.005) each give starts.
    starts : which of :data:`BODY_STARTS` are used.

    Shapes: points (N, 3), normals (N, 3) -> (FitResult, dict)
    """
    p, n = np.asarray(points, float), np.asarray(normals, float)
    if len(p) < 50:
        return None, {}
    R, _ = extrusion_frame(p, n)
    norm = normalize_cluster(p, n, rotation=R)
    profile = radius_profile(p, n, R)
    info: dict = {"symmetry_m": 0, "regressor_m": [], "regressor_p": []}
    counts: dict[int, np.ndarray | None] = {}  # m -> the regressor's parameters for it (None: the harmonic's)
    proposed: dict[int, list[str]] = {}  # m -> who proposed it
    if "symmetry" in starts:
        m, _, _ = dominant_harmonic(profile)  # symmetry_count without computing the profile again
        info["symmetry_m"] = int(m)
        if m >= 3:
            counts[m] = None
            proposed[m] = ["symmetry"]
    if "regressor" in starts and body_regressor is not None:
        pred, ms, probs = _body_prediction(norm.points_local, body_regressor, seed, regressor_points)
        if pred is not None:
            info["regressor_m"], info["regressor_p"] = [int(v) for v in ms], [round(float(v), 4) for v in probs]
            for m, pr in zip(ms, probs):
                if pr >= _MIN_PROBABILITY and m >= 3:
                    q = pred.copy()
                    q[0] = m
                    counts[int(m)] = q
                    proposed.setdefault(int(m), []).insert(0, "regressor")
    extra = []
    centre = section_centre(p, n, R)
    local = (p - centre) @ R
    radius = float(np.quantile(np.hypot(local[:, 0], local[:, 1]), 0.995))  # the outline's outer radius
    for m, pred in counts.items():
        phase = harmonic_phase(profile, m) if profile is not None else 0.0
        extra += _symmetry_starts(m, phase, R, centre, norm.scale, radius, pred)
    # the clusters' regressor is not asked: it sees a canonical supershape (its M need not be 4, a prism's)
    kinds = ["rounded_box"] if "rounded_box" in starts or not extra else []
    settings = FitSettings(kinds=tuple(kinds), max_points=max_points, max_nfev=max_nfev, exponent_max=exponent_max,
                           regressor_points=regressor_points, polish=2, polish_nfev=3 * max_nfev,
                           screen_nfev=max_nfev // 3, screen_keep=_SCREEN_KEEP)
    res = fit_primitive(p, n, settings, regressor=None, seed=seed, noise=noise, frame=R, extra_starts=extra,
                        name="body", fit_index=_balanced(p, n, R, max_points, seed))
    info["start"], info["m"] = res.source, int(round(float(res.primitive.shape[0])))
    # who proposed the winning m: the regressor and / or the harmonic; [] for a template's m = 4
    info["m_from"] = proposed.get(info["m"], []) if res.source.startswith(("symmetry-", "regressor-")) else []
    return res, info


def _balanced(points, normals, frame, n_points: int, seed: int) -> np.ndarray:
    """Indices of ``n_points`` refinement points, three quarters from the sides (where the section's sides,
    points, lobes or teeth are) and the rest from the caps, each a seeded random subset (farthest point
    sampling would pick the stray points first). A plain resample of a disc puts most points on its two caps: a
    13-tooth gear then has about five points a tooth."""
    n = np.asarray(normals, float)
    rng = np.random.default_rng(seed)
    side = np.flatnonzero(np.abs(n @ frame[:, 2]) < 0.5)
    cap = np.setdiff1d(np.arange(len(n)), side)
    want_side = min(len(side), (3 * n_points) // 4)
    want_cap = min(len(cap), n_points - want_side)
    out = [np.sort(rng.choice(idx, size=k, replace=False)) for idx, k in ((side, want_side), (cap, want_cap))
           if k > 0]
    return np.concatenate(out) if out else np.arange(min(len(n), n_points))


def flat_capped(result: FitResult, points, normals, noise: float | None = None) -> FitResult | None:
    """The fitted body with flat caps at the scan's two cap planes, or None when it has no such caps.

    The radial residual of a thin prism's cap points near its rim grows fast with range noise, so a noisy fit
    rounds the caps (profile exponents 10-20 instead of 100) and the assembly trims them with a box. Where the
    points facing along the body's axis (within 10°) form two planes across it, each at least 5 % of the points
    and flat to 3 noise sigma (robust spread), this variant sets the profile to a prism's (exponents 100, the
    bound) and the height to the planes' distance; the assembly keeps whichever explains the scan better.
    """
    prim = result.primitive
    p, n = np.asarray(points, float), np.asarray(normals, float)
    R = prim.matrix
    a = R[:, 2]
    c = n @ a
    top, bottom = c > _ALIGNED, c < -_ALIGNED
    if min(top.sum(), bottom.sum()) < 0.05 * len(p):
        return None
    h = (p - prim.translation) @ a
    ht, hb = float(np.median(h[top])), float(np.median(h[bottom]))
    sigma = float(noise) if noise else 2e-3 * float(np.linalg.norm(np.ptp(p, axis=0)))

    def spread(x):
        return 1.4826 * float(np.median(np.abs(x - np.median(x))))

    if ht <= hb or max(spread(h[top]), spread(h[bottom])) > 3.0 * sigma + 1e-9:
        return None
    shape = np.array(prim.shape, float)
    shape[4], shape[5:8] = 4, _FLAT_PROFILE  # the square profile: flat caps, straight sides
    scale = np.array(prim.scale, float)
    scale[2] = 0.5 * (ht - hb)
    start = Start("supershape", shape, R, prim.translation + 0.5 * (ht + hb) * a, scale, result.source + "+flat")
    return primitive_fit(p, start, noise=noise, name=prim.name, evaluations=result.evaluations)


def _body_prediction(local, model, seed: int, n_points: int):
    """(parameters (10,), top m (k,), probabilities (k,)) of the body regressor, or (None, ...) when it fails."""
    from .normalize import resample

    cloud = resample(local, n_points, seed)[None].astype(np.float32)
    try:
        pred, ms, probs = model.predict_symmetry(cloud, k=3, seed=seed)
    except REGRESSOR_ERRORS as exc:  # the symmetry and template starts still run: the fit says what it lacks
        fit_warning(f"the body regressor failed ({error_cause(exc)}); the body was fitted from the symmetry and "
                    f"template starts")
        return None, [], []
    pred = clip_prediction(np.array(pred[0], float))
    pred[4] = 4
    return pred, ms[0], probs[0]


def _symmetry_starts(m: int, phase: float, R, centre, scale, radius: float, pred=None) -> list:
    """The m-gon, an m-pointed star, for m >= 8 a disc with m shallow teeth (and the regressor's shape when
    given), turned so that their corners /
    points meet the measured ones and sized so that their outer radius is the outline's (a star's points
    reach 2-3 x its valleys: sized by the bounding box it would start twice too large)."""
    from regpn.polygon import polygon_params

    turn = phase - np.pi / m
    c, s = np.cos(turn), np.sin(turn)
    Rm = R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    profile = TEMPLATES["box"][5]
    star = np.array([m, 2.5, 7.0, 7.0, 4, profile, profile, profile, 1, 1], float)
    teeth = np.array([m, 20.0, 9.0, 9.0, 4, profile, profile, profile, 1, 1], float)  # points ~1.15 x the root
    tag = "regressor" if pred is not None else "symmetry"
    shapes = [(polygon_params(m), f"{tag}-{m}-polygon"), (star, f"{tag}-{m}-star")]
    if m >= 8:
        shapes.append((teeth, f"{tag}-{m}-teeth"))
    if pred is not None:
        shapes.append((pred, f"regressor-{m}"))
    out = []
    for shape, source in shapes:
        sized = np.array(scale, float)
        sized[:2] = radius / _outer_radius(shape)
        out.append(Start("supershape", shape, Rm, centre, sized, source))
    return out


def _outer_radius(shape) -> float:
    """Largest radius of a supershape's section r1(θ) (a = b = 1 scales)."""
    from regpn import supershape as ss

    theta = np.linspace(0.0, 2.0 * np.pi, 721)
    r = ss.superformula(theta, shape[0], shape[1], shape[2], shape[3], shape[8], shape[9])
    return float(np.max(r[np.isfinite(r)])) if np.isfinite(r).any() else 1.0
