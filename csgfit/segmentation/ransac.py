"""Seeded, vectorised RANSAC shape detection on oriented points (planes, cylinders, spheres, cones, tori).

Each round draws many minimal sets per kind at once (second and third points from the same random grid
cell as the first, at a random cell size, so small features get sampled), scores all hypotheses on a
subsample of the unassigned points, refits the best few locally (closed-form fits on their inliers) and
accepts the best valid shape (by MSAC support: inliers weighted by their residual) after a robust
least-squares refit, direction snapping and a split into connected pieces. Further candidates of the same round whose support survives the removal are accepted
too. A cylinder is all of a faceted prism's facets at once, so it outscores every single facet plane:
that is what keeps faceted CAD cylinders (30-60 flat sides) whole instead of cut into strips of planes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from regpn.threads import thread_limit
from csgfit.segmentation.clustering import dbscan_clusters
from csgfit.segmentation.config import SegmentationConfig
from csgfit.segmentation.fitting import (algebraic_fit, arc_span, cap_spread, cap_spread_threshold,
                                         least_squares_fit, model_direction, snap_direction, with_direction)
from csgfit.segmentation.shapes import (cone_from_three, cylinder_from_three, cylinder_from_two,
                                        distances, distances_and_alignment, plane_from_point_normal,
                                        sphere_from_two,
                                        torus_from_lines)

__all__ = ["Detection", "detect_shapes", "absorb_leftovers"]

_N_LEVELS = 5
_EXPLAINED = 0.7  # share of a candidate lying on earlier, adjacent surfaces that marks it as a crease band
_SURVIVE = 0.8  # a later candidate of a round is still trusted when this share of its inliers is left
_TORUS_POINTS = 6  # oriented points per torus hypothesis (the axis meets their normal lines)


@dataclass(frozen=True, eq=False)
class Detection:
    """One connected piece of one detected shape: ``kind``, packed ``model`` row (see ``shapes``),
    sorted point ``indices`` (K,), and ``arc`` (span fraction around the axis; 1.0 for planes/spheres)."""

    kind: str
    model: np.ndarray
    indices: np.ndarray
    arc: float


@dataclass(frozen=True)
class _Candidate:
    score: float
    kind: str
    model: np.ndarray
    inliers: np.ndarray


def detect_shapes(points: np.ndarray, normals: np.ndarray, *, eps: float, cluster_eps: float,
                  config: SegmentationConfig | None = None, seed: int = 0) -> list[Detection]:
    """Detect analytic shapes one after the other until too few points or no supported shape is left.

    Parameters
    ----------
    points, normals : ndarray
        Oriented cloud (unit outward normals).
    eps : float
        Inlier distance (scan units).
    cluster_eps : float
        DBSCAN radius that splits a shape's inliers into connected pieces.
    config : SegmentationConfig, optional
        ``trust_normals=False`` adds the crease-band test (estimated normals); None counts as trusted.
    seed : int

    Returns
    -------
    list of Detection, in detection order (pieces of one shape next to each other).

    Shapes:
        points (N, 3), normals (N, 3) -> [Detection(indices (K_i,)), ...]
    """
    with thread_limit(1, openmp=False, torch=False):  # small products, many times: see regpn.threads
        return _Detector(points, normals, eps, cluster_eps, config or SegmentationConfig(), seed).run()


def absorb_leftovers(points: np.ndarray, normals: np.ndarray, detections: list[Detection], *, eps: float,
                     reach: float, max_angle_deg: float = 60.0, k: int = 8) -> list[Detection]:
    """Give unassigned points to an adjacent detected surface they lie on.

    A left-over point joins the detection, among those of its ``k`` nearest assigned points within
    ``reach``, whose surface is nearest, if that is within ``eps`` and the normals differ by at most
    ``max_angle_deg``. This takes back crease points whose estimated normals blend two faces.

    Shapes:
        points (N, 3), normals (N, 3) -> detections with grown ``indices``
    """
    owner = np.full(len(points), -1, dtype=np.int64)
    for i, det in enumerate(detections):
        owner[det.indices] = i
    left, assigned = np.flatnonzero(owner < 0), np.flatnonzero(owner >= 0)
    if len(left) == 0 or len(assigned) == 0:
        return detections
    kk = min(k, len(assigned))
    near_d, near = cKDTree(points[assigned]).query(points[left], k=kk)
    cand = np.where(near_d.reshape(len(left), kk) <= reach, owner[assigned[near.reshape(len(left), kk)]], -1)
    best_d = np.full(len(left), np.inf)
    best = np.full(len(left), -1, dtype=np.int64)
    cos = np.cos(np.radians(max_angle_deg))
    for i in np.unique(cand[cand >= 0]).tolist():
        rows = np.flatnonzero((cand == i).any(axis=1))
        det = detections[i]
        dist, align = distances_and_alignment(det.kind, det.model[None], points[left[rows]], normals[left[rows]])
        ok = (dist[0] <= eps) & (align[0] >= cos) & (dist[0] < best_d[rows])
        best_d[rows[ok]], best[rows[ok]] = dist[0][ok], i
    if not (best >= 0).any():
        return detections
    return [Detection(d.kind, d.model, np.union1d(d.indices, left[best == i]), d.arc) if (best == i).any()
            else d for i, d in enumerate(detections)]


class _Detector:
    def __init__(self, points, normals, eps, cluster_eps, config, seed):
        self.p, self.n = np.asarray(points, np.float64), np.asarray(normals, np.float64)
        self.eps, self.cluster_eps, self.cfg = float(eps), float(cluster_eps), config
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.cos = np.cos(np.radians(config.normal_angle_deg))
        self.diag = float(np.linalg.norm(self.p.max(0) - self.p.min(0)))
        self.free = np.ones(len(self.p), bool)
        self.owner = np.full(len(self.p), -1, dtype=np.int64)
        self.found: list[Detection] = []
        self._assigned_tree = None
        self._assigned = np.zeros(0, dtype=np.int64)
        # a band eps wide collects points by chance in proportion to eps: noisy scans need more support
        widening = max(1.0, self.eps / max(config.eps_diag * self.diag, 1e-12))
        self.min_support = max(config.min_points,
                               int(config.min_support_frac * len(self.p) * widening))
        self.min_piece = max(config.cluster_min_points, int(config.min_piece_frac * self.min_support))
        self.dominant: list[np.ndarray] = []
        self.sphere_spread = cap_spread_threshold(config.min_cap_deg)
        smallest = max(8.0 * _median_nn(self.p, self.rng), self.diag / 64.0)
        self.levels = np.geomspace(smallest, self.diag / 2.0, _N_LEVELS)

    def run(self) -> list[Detection]:
        failures = 0
        while (self.free.sum() >= self.min_support and failures < self.cfg.max_failures
               and len(self.found) < self.cfg.max_shapes):
            accepted = 0
            self._assigned_tree = None
            for cand in self._propose():
                left = cand.inliers[self.free[cand.inliers]]
                if len(left) < max(self.min_support, _SURVIVE * len(cand.inliers)):
                    continue
                pieces = self._finalize(cand.kind, cand.model, left)
                for det in pieces:
                    self.free[det.indices] = False
                    self.owner[det.indices] = len(self.found)
                    self.found.append(det)
                accepted += len(pieces)
            failures = 0 if accepted else failures + 1
        return self.found

    def _explained(self, idx: np.ndarray) -> bool:
        """True when most points lie (by distance alone) on the surfaces of adjacent earlier detections:
        the band of a crease whose estimated normals blend two faces (a fake chamfer or fillet). Only
        asked for untrusted normals: with good normals the inlier test already rejects such bands, and
        distance alone would also reject narrow real faces next to big ones."""
        if not self.found:
            return False
        if self._assigned_tree is None:
            self._assigned = np.flatnonzero(self.owner >= 0)
            self._assigned_tree = cKDTree(self.p[self._assigned])
        dist, j = self._assigned_tree.query(self.p[idx], distance_upper_bound=self.cluster_eps)
        near = np.isfinite(dist)
        if near.sum() <= _EXPLAINED * len(idx):
            return False
        owners, close = self.owner[self._assigned[j[near]]], idx[near]
        on_surface = 0
        for o in np.unique(owners).tolist():
            det, pts = self.found[o], close[owners == o]
            d, _ = distances_and_alignment(det.kind, det.model[None], self.p[pts], self.n[pts])
            on_surface += int((d[0] <= self.eps).sum())
        return on_surface > _EXPLAINED * len(idx)

    # ------------------------------------------------------------------ one round of hypotheses
    def _propose(self) -> list[_Candidate]:
        rem = np.flatnonzero(self.free)
        score_idx = rem if len(rem) <= self.cfg.score_points else \
            np.sort(self.rng.choice(rem, self.cfg.score_points, replace=False))
        partners = self._partner_sampler(rem)
        cands: list[_Candidate] = []
        unexplored = 0.0
        for kind in self.cfg.shapes:
            models = self._hypotheses(kind, rem, partners)
            if len(models) == 0:
                continue
            dist, align = distances_and_alignment(kind, models, self.p[score_idx], self.n[score_idx])
            hits = (dist <= self.eps) & (align >= self.cos)
            picked = _diverse_best(hits, self.cfg.refine_top + 1)
            for h in picked[: self.cfg.refine_top]:
                cand = self._local_refit(kind, models[h], rem)
                if cand is not None:
                    cands.append(cand)
            if len(picked) > self.cfg.refine_top:  # best shape of this kind not examined this round
                unexplored = max(unexplored, hits[picked[-1]].sum() * len(rem) / len(score_idx))
        order = sorted(range(len(cands)), key=lambda i: (-cands[i].score, i))
        # the round's best is always tried; later ones only when no unexamined hypothesis could beat them
        # (overlaps with accepted shapes are caught by the survival test in run())
        return [cands[i] for k, i in enumerate(order) if k == 0 or cands[i].score >= unexplored]

    def _hypotheses(self, kind: str, rem: np.ndarray, partners) -> np.ndarray:
        h = self.cfg.hypotheses
        first = self.rng.integers(0, len(rem), h)
        if kind == "plane":
            i = rem[first]
            models, valid = plane_from_point_normal(self.p[i], self.n[i])
            return models[valid]
        second, ok2 = partners(first)
        if kind in ("sphere", "cylinder"):
            i, j = rem[first], rem[second]
            args = (self.p[i], self.n[i], self.p[j], self.n[j])
            if kind == "sphere":
                models, valid = sphere_from_two(*args)
            else:
                third, ok3 = partners(first)
                k = rem[third]
                two, v2 = cylinder_from_two(*args)
                three, v3 = cylinder_from_three(*args, self.p[k], self.n[k])
                half = np.arange(h) % 2 == 0  # half from normal-line crossings, half from circumcircles
                models = np.where(half[:, None], two, three)
                valid = np.where(half, v2, v3 & ok3 & (third != second))
            valid &= ok2
        elif kind == "torus":
            draws = [partners(first) for _ in range(_TORUS_POINTS - 1)]
            idx = np.stack([first] + [d[0] for d in draws], axis=1)
            valid = np.all([d[1] for d in draws], axis=0)
            valid &= np.array([len(set(row)) == _TORUS_POINTS for row in idx.tolist()])
            models, ok = torus_from_lines(self.p[rem[idx]], self.n[rem[idx]])
            valid &= ok
        else:  # cone
            third, ok3 = partners(first)
            i, j, k = rem[first], rem[second], rem[third]
            models, valid = cone_from_three(self.p[i], self.n[i], self.p[j], self.n[j], self.p[k], self.n[k])
            valid &= ok2 & ok3 & (third != second)
        return models[valid & self._plausible(kind, models)]

    def _partner_sampler(self, rem: np.ndarray):
        """Draw, for each first point, another unassigned point from the same grid cell at a random size."""
        pts = self.p[rem]
        shift = self.rng.random(3)
        tables = []
        for size in self.levels:
            cell = np.floor(pts / size + shift).astype(np.int64)
            cell -= cell.min(0)
            dims = cell.max(0) + 1
            key = cell[:, 0] + dims[0] * (cell[:, 1] + dims[1] * cell[:, 2])
            _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
            inverse = inverse.reshape(-1)
            order = np.argsort(inverse, kind="stable")
            tables.append((inverse, counts, np.cumsum(counts) - counts, order))

        def partners(first: np.ndarray):
            level = self.rng.integers(0, len(tables), len(first))
            u = self.rng.random(len(first))
            out = np.empty(len(first), dtype=np.int64)
            for li, (inverse, counts, starts, order) in enumerate(tables):
                sel = level == li
                c = inverse[first[sel]]
                out[sel] = order[starts[c] + np.minimum((u[sel] * counts[c]).astype(np.int64), counts[c] - 1)]
            return out, out != first

        return partners

    def _plausible(self, kind: str, models: np.ndarray) -> np.ndarray:
        ok = np.all(np.isfinite(models), axis=1)
        if kind in ("cylinder", "sphere"):
            r = models[:, 6] if kind == "cylinder" else models[:, 3]
            ok &= (r >= self.eps) & (r <= self.cfg.max_radius_diag * self.diag)
        elif kind == "cone":
            half = np.degrees(models[:, 6])
            ok &= (half >= self.cfg.cone_min_deg) & (half <= self.cfg.cone_max_deg)
            centre = self.p.mean(0)
            ok &= np.linalg.norm(models[:, :3] - centre, axis=1) <= self.diag
        elif kind == "torus":
            big, small = models[:, 6], models[:, 7]
            ok &= (small >= self.eps) & (big >= self.cfg.torus_min_ratio * small)
            ok &= big + small <= self.cfg.max_radius_diag * self.diag
            ok &= np.linalg.norm(models[:, :3] - self.p.mean(0), axis=1) <= self.diag
        return ok

    # ------------------------------------------------------------------ refits and acceptance
    def _inliers(self, kind: str, model: np.ndarray, idx: np.ndarray, scale: float = 1.0) -> np.ndarray:
        dist, align = distances_and_alignment(kind, model[None], self.p[idx], self.n[idx])
        return idx[(dist[0] <= scale * self.eps) & (align[0] >= self.cos)]

    def _local_refit(self, kind: str, model: np.ndarray, rem: np.ndarray) -> _Candidate | None:
        sign = model[-1] if kind != "plane" else 1.0
        inl = self._inliers(kind, model, rem, 2.0)
        for scale in (1.5, 1.0):
            if len(inl) < self.min_piece:
                return None
            refit = algebraic_fit(kind, self.p[inl], self.n[inl], sign)
            if refit is None or not self._plausible(kind, refit[None])[0]:
                return None
            model = refit
            inl = self._inliers(kind, model, rem, scale)
        if len(inl) < self.min_support or not self._covers(kind, model, inl)[0]:
            return None
        prior = {"cone": self.cfg.cone_prior, "torus": self.cfg.torus_prior}.get(kind, 1.0)
        return _Candidate(prior * self._support(kind, model, inl), kind, model, inl)

    def _support(self, kind: str, model: np.ndarray, inl: np.ndarray) -> float:
        """MSAC support: each inlier counts ``1 - (d / eps)^2`` (Torr & Zisserman), so a shape that only
        approximates a surface within the band (a sphere or torus across a narrow cone) scores below the
        shape the points lie on, whose residuals are at the noise level."""
        d = distances(kind, model[None], self.p[inl])[0] / self.eps
        return float(np.sum(1.0 - np.minimum(d * d, 1.0)))

    def _covers(self, kind: str, model: np.ndarray, idx: np.ndarray) -> tuple[bool, float]:
        """Coverage test: gap-free arc around the axis (cylinders, cones, tori), a cap (spheres; tori too: around
        the tube, a bead or groove, not a sliver of it)."""
        if kind == "plane":
            return True, 1.0
        if kind == "sphere":
            return cap_spread(self.n[idx]) >= self.sphere_spread, 1.0
        axis, base = (model[:3], model[3:6]) if kind == "cylinder" else (model[3:6], model[:3])
        span, fill = arc_span(self.p[idx], axis, base)
        ok = span * 360.0 >= self.cfg.min_arc_deg and fill >= self.cfg.min_arc_fill
        if kind == "torus":
            ok = ok and cap_spread(self.n[idx]) >= self.sphere_spread
        return ok, span

    def _finalize(self, kind: str, model: np.ndarray, idx: np.ndarray) -> list[Detection]:
        model = least_squares_fit(kind, model, self.p[idx], self.n[idx], 0.5 * self.eps, seed=self.seed)
        rem = np.flatnonzero(self.free)
        inl = self._inliers(kind, model, rem)
        model, inl = self._snapped(kind, model, inl, rem)
        if len(inl) < self.min_support or not self._plausible(kind, model[None])[0]:
            return []
        if self.cfg.trust_normals is False and self._explained(inl):
            return []
        labels = dbscan_clusters(self.p[inl], eps=self.cluster_eps, min_points=self.cfg.cluster_min_points)
        out = []
        for lab in range(labels.max() + 1):
            piece = inl[labels == lab]
            if len(piece) < self.min_piece:
                break  # labels are ordered by size
            ok, arc = self._covers(kind, model, piece)
            if ok:
                out.append(Detection(kind, model, piece, arc))
        direction = model_direction(kind, model)
        if out and direction is not None:
            unit = direction / np.linalg.norm(direction)
            if not any(abs(unit @ d) > np.cos(np.radians(0.5)) for d in self.dominant):
                self.dominant.append(unit)
        return out

    def _snapped(self, kind: str, model: np.ndarray, inl: np.ndarray, rem: np.ndarray):
        direction = model_direction(kind, model)
        target = None if direction is None else snap_direction(direction, self.dominant, self.cfg.snap_axes_deg)
        if target is None or len(inl) < 3:
            return model, inl
        snapped = with_direction(kind, model, target)
        base = algebraic_fit(kind, self.p[inl], self.n[inl], model[-1] if kind != "plane" else 1.0,
                             axis=model_direction(kind, snapped))
        if base is None:
            return model, inl
        snapped = least_squares_fit(kind, with_direction(kind, base, target), self.p[inl], self.n[inl],
                                    0.5 * self.eps, fix_direction=True, seed=self.seed)
        snapped_inl = self._inliers(kind, snapped, rem)
        if len(snapped_inl) >= 0.95 * len(inl):
            return snapped, snapped_inl
        return model, inl


def _diverse_best(hits: np.ndarray, top: int, min_hits: int = 3) -> list[int]:
    """Indices of up to ``top`` best-supported hypotheses that explain mostly different points, so one
    round can accept several distinct shapes. Shapes: hits (H, S) bool -> [int, ...]"""
    counts = hits.sum(axis=1)
    taken = np.zeros(hits.shape[1], bool)
    picked: list[int] = []
    for h in np.argsort(-counts, kind="stable").tolist():
        if counts[h] < min_hits or len(picked) >= top:
            break
        if (hits[h] & taken).sum() <= 0.5 * counts[h]:
            picked.append(h)
            taken |= hits[h]
    return picked


def _median_nn(points: np.ndarray, rng: np.random.Generator, n: int = 2000) -> float:
    probe = points if len(points) <= n else points[rng.choice(len(points), n, replace=False)]
    return float(np.median(cKDTree(points).query(probe, k=2)[0][:, 1]))
