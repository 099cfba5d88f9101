"""Normals for clouds that come without them: PCA, crease sharpening, consistent outward orientation.

Orientation runs in two steps. A minimum spanning tree over the k-NN graph propagates a sign from point
to point (Hoppe et al. 1992, with a crease-aware agreement test), which makes smooth patches consistent.
Once shape detection has cut the cloud into surface patches, each patch is voted outward by ray parity
(:func:`inward_patches`): that repairs patches the tree linked the wrong way (thin walls, acute wedges,
noise).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, depth_first_order, minimum_spanning_tree
from scipy.spatial import cKDTree

from regpn.threads import budget

__all__ = ["local_planes", "estimate_normals", "orient_outward", "inward_patches"]

_NORMAL_K_PER_NOISE = 68.0  # k giving a ~3 degree PCA normal error: 2 sqrt(pi) sigma / (spacing k) = tan 3 deg
_MAX_NORMAL_K = 64
_SHARPEN_CANDIDATES = 16
_CHUNK = 4096
_MIN_PATCH = 20
_MAX_PATCHES = 64
_RAYS_PER_PATCH = 24
_FLIP_MAJORITY = 0.75
_MIN_FLIP_VOTES = 4


def local_planes(points: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane of each point's neighbourhood (PCA).

    Returns the unit plane normal (unoriented) and the RMS distance of the neighbours to that plane.

    Shapes:
        points (N, 3), neighbours (N, k) int -> normals (N, 3), rms (N,)
    """
    nb = points[neighbours]
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / neighbours.shape[1]
    evals, evecs = np.linalg.eigh(cov)
    return evecs[:, :, 0], np.sqrt(np.maximum(evals[:, 0], 0.0))


def estimate_normals(points: np.ndarray, tree: cKDTree, pca_normals: np.ndarray, neighbours: np.ndarray,
                     noise: float, spacing: float) -> np.ndarray:
    """Unit outward normals: PCA over a neighbourhood that grows with the noise (the PCA normal error is
    ~ noise / (spacing k)), crease sharpening, then :func:`orient_outward`.

    Shapes:
        points (N, 3), pca_normals (N, 3), neighbours (N, k+1) (column 0 = the point) -> (N, 3)
    """
    k = neighbours.shape[1] - 1
    kn = int(min(np.clip(np.ceil(_NORMAL_K_PER_NOISE * noise / max(spacing, 1e-300)), k, _MAX_NORMAL_K),
                 len(points) - 1))
    nbr, normals = neighbours, pca_normals
    if kn > k:
        nbr = tree.query(points, k=kn + 1, workers=budget())[1]
        normals = local_planes(points, nbr)[0]
    sharp = _sharpen_normals(points, normals, nbr, max(2.0 * noise, 0.1 * spacing))
    return orient_outward(points, sharp, neighbours, noise=noise)


def orient_outward(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray, *,
                   noise: float) -> np.ndarray:
    """Flip unoriented normals so they are consistent and point out of the part.

    Two neighbours agree when ``c = n_i.n_j - 2 (n_i.d)(n_j.d) / (|d|^2 + 9 noise^2) > 0`` (``d`` from one
    to the other). On a smooth patch that is Hoppe's ``n_i.n_j > 0``; across a crease, convex or concave,
    outward normals see the other point on opposite sides (``(n_i.d)(n_j.d) < 0``), which also holds for
    acute wedges and the two sides of thin walls, where ``n_i.n_j < 0``. The spanning tree prefers
    confident (large ``|c|``) links; each connected piece is then flipped to positive signed volume
    ``sum((p - c) . n)``. Patches the tree linked the wrong way are repaired later, per detected segment,
    by :func:`inward_patches`.

    Shapes:
        points (N, 3), normals (N, 3), neighbours (N, k+1) -> (N, 3)
    """
    n = len(points)
    rows = np.repeat(np.arange(n), neighbours.shape[1] - 1)
    cols = neighbours[:, 1:].reshape(-1)
    agree = _agreement(points, normals, rows, cols, noise)
    graph = coo_matrix((1.0 - np.minimum(np.abs(agree), 1.0) + 1e-6, (rows, cols)), shape=(n, n)).tocsr()
    tree_graph = minimum_spanning_tree(graph.maximum(graph.T))
    tree_graph = tree_graph.maximum(tree_graph.T)
    n_comp, comp = connected_components(tree_graph, directed=False)
    sign = np.ones(n)
    for c in range(n_comp):
        members = np.flatnonzero(comp == c)
        order, parent = breadth_first_order(tree_graph, members[0], directed=False, return_predecessors=True)
        rel = np.sign(_agreement(points, normals, order[1:], parent[order[1:]], noise) + 1e-300)
        s = sign.tolist()  # propagate parent -> child in BFS order (parents always come first)
        par = parent.tolist()
        for node, r in zip(order[1:].tolist(), rel.tolist()):
            s[node] = s[par[node]] * r
        sign = np.asarray(s)
        if np.mean(sign[rows] * sign[cols] * agree < -0.5) > _REPAIR_SHARE:  # k-NN edges that disagree clearly
            sign = _repair_cuts(tree_graph, order[0], rows, cols, agree, sign, float(neighbours.shape[1] - 1))
        piece = normals[order] * sign[order, None]
        if np.einsum("ij,ij->", points[order] - points[order].mean(0), piece) < 0:
            sign[order] *= -1.0
    return normals * sign[:, None]


def inward_patches(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, tree: cKDTree, *,
                   noise: float, spacing: float, seed: int = 0) -> np.ndarray:
    """Ray-parity vote per labelled patch: True where the patch's normals point into the part.

    From a point of a closed surface a ray along the outward normal crosses the surface an even number of
    times, along the inward one an odd number. Rays are marched in steps of ``r`` (a little over the
    sample spacing and noise); a crossing is a run of steps with a cloud point within ``r`` (or a change of
    segment label inside a run, where two walls closer than ``r`` merge). Near the start
    the patch's own points and surfaces the ray runs along are ignored, while the far side of a thin wall,
    facing the ray, still counts. A ray that is
    even (or odd) both ways abstains; a patch flips on a clear majority (3 in 4, at least 4 rays). Open scans give
    abstentions, not flips.

    Shapes:
        points (N, 3), normals (N, 3), labels (N,) int (-1 = no patch) -> (labels.max() + 1,) bool
    """
    flip = np.zeros(int(labels.max()) + 1 if len(labels) else 0, bool)
    ids, counts = np.unique(labels[labels >= 0], return_counts=True)
    order = np.argsort(-counts, kind="stable")
    order = order[counts[order] >= _MIN_PATCH][:_MAX_PATCHES]
    if len(order) == 0:
        return flip
    rng = np.random.default_rng(seed)
    big = ids[order]
    starts = np.concatenate([rng.choice(np.flatnonzero(labels == p), min(_RAYS_PER_PATCH, int(c)), replace=False)
                             for p, c in zip(big.tolist(), counts[order].tolist())])
    r = 1.5 * spacing + 2.0 * noise
    lo, hi = points.min(0) - r, points.max(0) + r
    steps = np.arange(1, int(np.ceil(np.linalg.norm(hi - lo) / r)) + 1) * r
    crossings = []
    near_start = steps[None, :] < 3.0 * r
    for direction in (1.0, -1.0):
        d = direction * normals[starts]
        samples = points[starts, None, :] + steps[None, :, None] * d[:, None, :]
        dist, nearest = tree.query(samples.reshape(-1, 3), k=1, distance_upper_bound=r, workers=budget())
        nearest = np.minimum(nearest, len(points) - 1).reshape(samples.shape[:2])
        hit = np.isfinite(dist).reshape(samples.shape[:2]) & np.all((samples >= lo) & (samples <= hi), axis=2)
        # near the start, the point's own surface and faces the ray runs along (at an edge) are no crossing;
        # the far side of a thin wall, facing the ray, is
        facing = np.abs(np.einsum("rtj,rj->rt", normals[nearest], d)) >= 0.5
        hit &= ~(near_start & ((labels[nearest] == labels[starts][:, None]) | ~facing))
        crossings.append(_crossings(hit, np.where(hit, labels[nearest], -1)))
    out_even, in_odd = crossings[0] % 2 == 0, crossings[1] % 2 == 1
    votes = np.where(out_even & in_odd, 1, np.where(~out_even & ~in_odd, -1, 0))
    owner = labels[starts]
    for p in big.tolist():
        yes, no = int((votes[owner == p] > 0).sum()), int((votes[owner == p] < 0).sum())
        flip[p] = no >= _MIN_FLIP_VOTES and no >= _FLIP_MAJORITY * (yes + no)
    return flip


# ----------------------------------------------------------------------------------------------- helpers
#: Rounds of :func:`_repair_cuts` (each flips the one subtree that helps most).
_REPAIR_ROUNDS = 4
#: :func:`_repair_cuts` runs when more than this share of the k-NN edges clearly disagree (agreement below -0.5)
#: with the propagated signs: 0.25 % where the tree found its way (noise, creases), 1.6-7.6 % where one wrong link
#: flipped a third of the part (InverseCSG 114, 127, 129 through the virtual scanner).
_REPAIR_SHARE = 0.005
#: ... and flips a subtree only where the edges leaving it disagree by at least this much on average (not the mixed
#: evidence of a cage of thin bars: InverseCSG 131 keeps its 4 % inward normals at -0.1, gets 6 % at -0.05; 129's
#: flipped third needs -0.1).
_REPAIR_MEAN = -0.1


def _repair_cuts(tree_graph, root: int, rows, cols, agree, sign, min_gain: float) -> np.ndarray:
    """Undo wrong links of the spanning tree: flip the subtree below a tree edge when the k-NN edges that leave
    it disagree with the propagated signs in sum.

    Propagation trusts one path from the root to every point, so one confidently wrong link (across a thin wall
    or a crease the agreement test misreads) flips everything below it, a third of a part at a time; the other
    k-NN edges along that subtree's border, one the tree did not follow, say so. Cutting the tree edge above x
    and flipping subtree(x) changes the summed agreement ``sum s_i s_j c_ij`` of all k-NN edges by ``-2 S(x)``,
    with ``S(x)`` the sum over the edges with one end in subtree(x); every ``S(x)`` at once: each edge (u, v)
    adds its value at u and v and takes it twice at their lowest common ancestor, and ``S`` is the subtree sum of
    that. Up to :data:`_REPAIR_ROUNDS` times the subtree with the most negative ``S`` (below ``-min_gain``) is
    flipped. Only the root's connected piece (``root``) is touched.

    Shapes: rows, cols, agree (E,), sign (N,) -> (N,)
    """
    order, parent = depth_first_order(tree_graph, root, directed=False, return_predecessors=True)
    if len(order) < 3:
        return sign
    n = len(sign)
    member = np.zeros(n, bool)
    member[order] = True
    keep = member[rows] & member[cols]
    r, c, a = rows[keep], cols[keep], agree[keep]
    par = parent.copy()
    par[root] = root
    depth = np.zeros(n, np.int64)
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(len(order))
    for node, p in zip(order[1:].tolist(), par[order[1:]].tolist()):  # preorder: parents first
        depth[node] = depth[p] + 1
    size = np.ones(n, np.int64)
    for node, p in zip(order[:0:-1].tolist(), par[order[:0:-1]].tolist()):  # children before parents
        size[p] += size[node]
    up = [par]
    for _ in range(int(depth.max()).bit_length()):
        up.append(up[-1][up[-1]])
    lca = _lowest_common_ancestors(r, c, depth, up)
    children = order[:0:-1].tolist(), par[order[:0:-1]].tolist()

    def crossing(w):
        """Sum of ``w`` over the edges with one end in each subtree (see above)."""
        acc = (np.bincount(r, w, n) + np.bincount(c, w, n) - 2.0 * np.bincount(lca, w, n)).tolist()
        for node, p in zip(*children):  # subtree sums, children before parents
            acc[p] += acc[node]
        out = np.asarray(acc)
        out[root] = 0.0
        return out

    count = crossing(np.ones(len(r)))
    sign = sign.copy()
    for _ in range(_REPAIR_ROUNDS):
        S = crossing(sign[r] * sign[c] * a)
        S = np.where(member & (S < _REPAIR_MEAN * count), S, np.inf)
        x = int(np.argmin(S))
        if not S[x] < -min_gain:
            break
        sign[order[pos[x]:pos[x] + size[x]]] *= -1.0
    return sign


def _lowest_common_ancestors(u, v, depth, up) -> np.ndarray:
    """Lowest common ancestor of each pair by binary lifting (``up[j]``: the 2^j-th ancestor, the root its own).
    Shapes: u, v (E,) -> (E,)"""
    u, v = u.copy(), v.copy()
    swap = depth[u] < depth[v]
    u[swap], v[swap] = v[swap], u[swap]
    diff = depth[u] - depth[v]
    for j, table in enumerate(up):
        hop = (diff >> j) & 1 == 1
        u[hop] = table[u[hop]]
    for table in reversed(up):
        step = table[u] != table[v]
        u[step], v[step] = table[u[step]], table[v[step]]
    return np.where(u == v, u, up[0][u])


def _agreement(points, normals, i, j, noise: float) -> np.ndarray:
    """Orientation agreement ``c`` of point pairs (see :func:`orient_outward`). Shapes: i, j (E,) -> (E,)."""
    d = points[j] - points[i]
    ni, nj = normals[i], normals[j]
    across = np.einsum("ij,ij->i", ni, d) * np.einsum("ij,ij->i", nj, d) / (
        np.einsum("ij,ij->i", d, d) + 9.0 * noise ** 2 + 1e-300)
    return np.einsum("ij,ij->i", ni, nj) - 2.0 * across


def _crossings(hit: np.ndarray, label: np.ndarray) -> np.ndarray:
    """Surfaces crossed per ray: runs of hits, plus label changes inside a run (two walls closer than the
    probe radius merge into one run but keep their segment labels). Shapes: (R, T) -> (R,)."""
    steps = np.arange(hit.shape[1])[None, :]
    last = np.maximum.accumulate(np.where(label >= 0, steps, 0), axis=1)
    seen = np.take_along_axis(label, last, axis=1)  # latest labelled hit so far
    change = hit[:, 1:] & hit[:, :-1] & (label[:, 1:] >= 0) & (seen[:, :-1] >= 0) & (label[:, 1:] != seen[:, :-1])
    return (hit[:, 1:] & ~hit[:, :-1]).sum(axis=1) + hit[:, 0] + change.sum(axis=1)


def _sharpen_normals(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray, tau: float) -> np.ndarray:
    """Keep creases sharp: give each point the neighbour PCA normal whose plane through the point holds
    most of the neighbourhood (Gaussian weights of width ``tau``).

    A PCA normal near an edge blends both faces; a neighbour further inside the point's own face has the
    clean face normal, and only that face's plane passes through the point and its face neighbours.
    """
    n, k = neighbours.shape
    cols = np.unique(np.linspace(0, k - 1, min(k, _SHARPEN_CANDIDATES)).astype(int))  # col 0 = the point
    out = np.empty_like(normals)
    for start in range(0, n, _CHUNK):
        nb = neighbours[start:start + _CHUNK]
        offsets = points[nb] - points[start:start + _CHUNK, None, :]
        cand = normals[nb[:, cols]]
        resid = np.einsum("nci,nmi->ncm", cand, offsets)
        resid /= tau  # in place, the same values as exp(-(resid / tau) ** 2) without four temporaries
        np.square(resid, out=resid)
        np.negative(resid, out=resid)
        np.exp(resid, out=resid)
        best = np.argmax(resid.sum(axis=2), axis=1)  # ties -> the point's own
        out[start:start + _CHUNK] = cand[np.arange(len(nb)), best]
    return out
