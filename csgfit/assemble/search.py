"""Search a CSG sequence over cached candidate inside tests (labelled-sample objective).

A solution is a left-deep sequence of ``(op, candidate)`` steps applied to the empty set: ``union`` with
solids, ``difference`` with cavities, ``intersection`` with solids. The objective is the weighted label
error of the samples plus ``penalty`` per primitive. Forward selection is a beam search (width
``beam``, and a side slot for the best move unlike those the beam kept: :data:`DIVERSE_SLOTS`); every step
scores all candidates at once with two matrix-vector products on the (candidates x samples) inside matrix. Then a pruning pass removes steps and a reordering pass moves steps
while the objective does not increase. The search runs separately on each connected component of the
candidates' overlap graph (Friedrich et al.): candidates that share no sample cannot interact.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from regpn.threads import thread_limit

__all__ = ["SearchResult", "search", "merge_samples", "pack_columns", "apply_sequence", "prefix_states", "suffix_maps",
           "overlap_components", "box_components"]

OPS = ("union", "difference", "intersection")
#: Beyond the beam's best entries, DIVERSE_SLOTS more go to the best moves unlike every kept one: two moves from
#: one partial tree whose changes (the samples each adds or removes) differ by less than NEAR_DUPLICATE of their
#: union's weight are alike. The readings of one face's extent as several boxes (a few tenths of a millimetre
#: taller, a few millimetres wider) otherwise fill the beam and push out the move that leads to the answer.
#: Measured on thin walls: a 2 mm curved shell's edge slabs came in variants 1-2 % apart and filled a beam of 3
#: ahead of the outer cylinder (the shell came back as a solid slab); a cup's bottom disc in eight variants 3-9 %
#: apart ahead of its outer cylinder (the cup came back as the disc, then as its hull).
NEAR_DUPLICATE = 0.1
DIVERSE_SLOTS = 1
#: Moves each beam entry proposes, per beam slot (so that a move unlike the best few is among them).
MOVES_PER_ENTRY = 4


@dataclass(frozen=True)
class SearchResult:
    """steps: tuple of (op, candidate index); error: weighted label error; objective: error + penalty
    x steps; components: number of overlap components searched."""

    steps: tuple
    error: float
    objective: float
    components: int


def search(inside: np.ndarray, labels: np.ndarray, weight: np.ndarray, roles: np.ndarray, *,
           penalty: float, beam: int = 3, max_steps: int = 48, intersection: bool = True,
           boxes: np.ndarray | None = None, split: bool = True, min_gain: float = 0.0,
           groups: np.ndarray | None = None, stop: Callable[[], bool] | None = None) -> SearchResult:
    """Find a low-objective sequence.

    ``groups`` (K,) int: candidates of one group >= 0 are alternatives (the variants of a part's body): a
    sequence uses at most one of them. -1: no group.

    ``min_gain``: a beam step counts as progress (resetting the patience) only when it lowers the best
    objective by more than this (objective units; 0: any gain above rounding).

    ``boxes`` (K, 2, 3): world bounding boxes of the candidates; when given, the overlap graph links
    candidates whose boxes intersect (conservative and cheap), else candidates sharing a sample.
    ``split=False`` searches all candidates together.

    ``stop``: asked between search steps (a fit's time budget, :mod:`csgfit.budget`); once it returns True the
    search takes no further beam, insertion or reordering step and returns the best sequence it has (pruned).

    Shapes: inside (K, S) bool, labels (S,) bool, weight (S,), roles (K,) int (+1 solid, -1 cavity)
    -> SearchResult
    """
    K, S = inside.shape
    labels = np.asarray(labels, bool)
    weight = np.asarray(weight, float)
    active = inside.any(0)
    const = float(np.sum(weight[~active & labels]))  # inside samples no candidate covers: always wrong
    if not split:
        comps = [np.arange(K)] if K else []
    else:
        comps = overlap_components(inside[:, active]) if boxes is None else box_components(boxes)
    steps: list = []
    err = const
    with thread_limit(1, openmp=False, torch=False):  # small products, many times: see regpn.threads
        for comp in comps:
            rows = inside if len(comp) == K else inside[comp]  # rows first, then columns: no (K, S) index grid
            cols = rows.any(0) & active
            sub, sub_labels, sub_weight = merge_samples(rows[:, cols], labels[cols], weight[cols])
            res = _search_component(sub, sub_labels, sub_weight, roles[comp], penalty, beam, max_steps,
                                    intersection, min_gain, groups=None if groups is None else groups[comp],
                                    stop=stop)
            steps.extend((op, int(comp[k])) for op, k in res[0])
            err += res[1]
    # samples of components that stay empty still count when labelled inside (already in res[1])
    return SearchResult(tuple(steps), float(err), float(err + penalty * len(steps)), len(comps))


def merge_samples(inside: np.ndarray, labels: np.ndarray, weight: np.ndarray):
    """Samples inside the same candidates and with the same label as one sample of their summed weight.

    Every quantity of the search is a weighted sum over samples of a function of (membership bits, label),
    so the merged problem has the same objective for every sequence (up to the order of the float sums);
    samples deep in one region share their bits: InverseCSG 096's 808 candidates x 39,044 samples merge to
    2,833 columns. Columns keep the order of their first sample.

    Shapes: inside (K, S) bool, labels (S,), weight (S,) -> inside (K, U), labels (U,), weight (U,)
    """
    labels = np.asarray(labels, bool)
    if inside.shape[1] == 0:
        return inside, labels, np.asarray(weight, float)
    packed = pack_columns(inside, labels)  # (S, bytes)
    keys = packed.view(np.dtype((np.void, packed.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    w = np.bincount(rank[inverse.ravel()], weights=np.asarray(weight, float), minlength=len(order))
    cols = first[order]
    return inside[:, cols], labels[cols], w


def pack_columns(inside: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Every column of ``inside`` with ``last`` below it as bytes (8 rows a byte, big-endian bits, zero padded):
    ``np.packbits(np.vstack([inside, last[None]]), axis=0).T``, without the stacked copy and without packing
    along a strided axis: a column-major ``inside`` (what ``a[:, mask]`` returns) is packed along its
    contiguous columns, a row-major one by shifts and ors of whole rows (no strided pass over the matrix).

    Shapes: inside (K, S) bool, last (S,) bool -> (S, ceil((K + 1) / 8)) uint8, C-contiguous
    """
    K, S = inside.shape
    nbytes = (K + 1 + 7) // 8
    bit = np.asarray(last, bool).view(np.uint8) << (7 - K % 8)
    if inside.flags["F_CONTIGUOUS"] and not inside.flags["C_CONTIGUOUS"]:
        out = np.zeros((S, nbytes), dtype=np.uint8)
        out[:, :(K + 7) // 8] = np.packbits(inside.T, axis=1)
        out[:, K // 8] |= bit
        return out
    out = np.zeros((nbytes, S), dtype=np.uint8)
    rows = np.ascontiguousarray(inside).view(np.uint8)
    for b in range(8):
        sel = rows[b::8]  # rows b, b + 8, ...: bit b of bytes 0, 1, ... of their columns
        out[:len(sel)] |= sel << (7 - b)
    out[K // 8] |= bit
    return np.ascontiguousarray(out.T)


def apply_sequence(inside: np.ndarray, steps) -> np.ndarray:
    """The sample membership of a sequence. Shapes: inside (K, S), steps -> (S,) bool"""
    state = np.zeros(inside.shape[1], dtype=bool)
    for op, k in steps:
        if op == "union":
            state |= inside[k]
        elif op == "difference":
            state &= ~inside[k]
        else:
            state &= inside[k]
    return state


def overlap_components(inside: np.ndarray) -> list[np.ndarray]:
    """Candidate index groups of the overlap graph (an edge where two candidates share a sample), ordered
    by their smallest index. Shapes: (K, S) bool -> list of (k_i,) int arrays"""
    K = inside.shape[0]
    if K == 0:
        return []
    A = csr_matrix(inside.astype(np.float32))
    G = (A @ A.T) > 0
    n, lab = connected_components(G, directed=False)
    groups = [np.nonzero(lab == c)[0] for c in range(n)]
    return sorted(groups, key=lambda g: int(g[0]))


def box_components(boxes: np.ndarray, block: int = 256) -> list[np.ndarray]:
    """Like :func:`overlap_components` from world bounding boxes. Shapes: (K, 2, 3) -> list of arrays

    Exact, without the K x K overlap matrix (quadratic in memory and, through its sparse copy, in time: 2.1 s
    at 6,000 candidates): ``block`` boxes at a time, in the order of their lowest x, are compared with the boxes
    whose x range meets theirs, the components of that block's overlaps are found on a small graph, and each of
    its boxes is linked to its local component's first box; the components of those links are the overlap
    graph's (every overlap is seen by the block of one of its boxes)."""
    b = np.asarray(boxes, float)
    K = len(b)
    if K == 0:
        return []
    lo, hi = b[:, 0], b[:, 1]
    by_x = np.argsort(lo[:, 0], kind="stable")  # a sweep along x: a block meets only boxes that start before it ends
    lo_x = lo[by_x, 0]
    links_from, links_to = [], []
    for s in range(0, K, block):
        rows = by_x[s:s + block]
        near = by_x[:np.searchsorted(lo_x, hi[rows, 0].max(), side="right")]
        near = near[hi[near, 0] >= lo[rows, 0].min()]
        ov = np.all((lo[rows, None, :] <= hi[None, near, :]) & (lo[None, near, :] <= hi[rows, None, :]), axis=2)
        hit = ov.any(0)
        cols = near[hit]
        r, c = np.nonzero(ov[:, hit])
        n = len(rows) + len(cols)  # nodes: the block's boxes, then the boxes they overlap
        local = csr_matrix((np.ones(len(r), dtype=bool), (r, c + len(rows))), shape=(n, n))
        _, lab = connected_components(local, directed=False)
        nodes = np.r_[rows, cols]
        first = np.empty(int(lab.max()) + 1, dtype=np.int64)
        first[lab[::-1]] = nodes[::-1]  # each local component's first node
        links_from.append(nodes)
        links_to.append(first[lab])
    f, t = np.concatenate(links_from), np.concatenate(links_to)
    n, lab = connected_components(csr_matrix((np.ones(len(f), dtype=bool), (f, t)), shape=(K, K)), directed=False)
    order = np.argsort(lab, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(lab[order])) + 1)
    return sorted(groups, key=lambda g: int(g[0]))


# ------------------------------------------------------------------------------------------------
def _blocked(steps, groups) -> set:
    """Candidates a sequence may not add: those it uses and the other members of their groups."""
    used = {k for _, k in steps}
    if groups is None:
        return used
    taken = {int(groups[k]) for k in used if groups[k] >= 0}
    return used | {int(j) for j in np.flatnonzero(np.isin(groups, list(taken)))} if taken else used


def _search_component(C, labels, weight, roles, penalty, beam, max_steps, intersection, min_gain=0.0,
                      patience=3, groups=None, stop=None):
    Cf = C.astype(np.float32)
    signed = (weight * np.where(labels, 1.0, -1.0)).astype(np.float32)
    err0 = float(np.sum(weight[labels]))
    # beam entries: (objective, error, steps, state); ``side``: the DIVERSE_SLOTS entries beside the beam
    beam_set = [(err0, err0, (), np.zeros(C.shape[1], dtype=bool))]
    side: list = []
    best = beam_set[0]
    stale = 0
    halt = stop or (lambda: False)
    for step in range(max_steps):
        if step and halt():
            break
        # every move may enter the beam, even a worsening one (a solid that only pays off once its
        # cavities are cut); the best state seen so far is the answer. Proposals: (objective, error, steps,
        # parent, the parent's own beam (True) or the side, whether among the parent's best ``beam`` moves)
        proposals = []
        for parents, own in ((beam_set, True), (side, False)):
            for obj, err, steps, state in parents:
                used = _blocked(steps, groups)
                n = MOVES_PER_ENTRY * beam if own and DIVERSE_SLOTS else beam
                for rank, (op, k, gain) in enumerate(_best_moves(Cf, signed, state, roles, used, n, bool(steps),
                                                                 intersection)):
                    proposals.append((err - gain + penalty * (len(steps) + 1), err - gain, steps + ((op, k),),
                                      state, own, rank < beam))
        if not proposals:
            break
        proposals.sort(key=lambda p: (p[0], p[2]))
        # the beam: the best ``beam`` distinct states among the beam's own best moves (the side never changes it)
        nxt, seen, kept = [], set(), []
        states = {}
        for i, (obj, err, steps, parent, own, top) in enumerate(proposals):
            if not (own and top):
                continue
            state = states[i] = apply_sequence_step(parent, C, steps[-1])  # the parent's state and one more step
            key = state.tobytes()
            if key in seen:
                continue
            seen.add(key)
            nxt.append((obj, err, steps, state))
            kept.append((id(parent), state != parent))
            if len(nxt) == beam:
                break
        # the side: the best other moves unlike every move the beam kept from the same partial tree (not another
        # reading of a face already in the beam)
        side = []
        for i, (obj, err, steps, parent, own, top) in enumerate(proposals):
            if len(side) >= DIVERSE_SLOTS:
                break
            state = states[i] if i in states else apply_sequence_step(parent, C, steps[-1])
            key = state.tobytes()
            if key in seen:
                continue
            change = state != parent
            if any(pid == id(parent) and _near_duplicate(change, other, weight) for pid, other in kept):
                continue
            seen.add(key)
            side.append((obj, err, steps, state))
        beam_set = nxt or side
        top_entry = min(nxt + side, key=lambda e: (e[0], e[2]))
        if top_entry[0] < best[0] - max(1e-9, min_gain):
            best, stale = top_entry, 0
        else:
            stale += 1
            if stale >= patience:
                break
    if not best[2]:
        return [], err0
    steps = _prune(C, labels, weight, list(best[2]), penalty)
    steps = _improve(C, Cf, labels, weight, roles, steps, penalty, max_steps, intersection, groups=groups,
                     stop=halt)
    steps = _reorder(C, labels, weight, steps, penalty, stop=halt)
    steps = _prune(C, labels, weight, steps, penalty)
    return steps, _error(C, labels, weight, steps)


def _improve(C, Cf, labels, weight, roles, steps, penalty, max_steps, intersection, rounds: int = 32, groups=None,
             stop=None):
    """Insert the best step at the best position (not only at the end) while that lowers the objective,
    pruning after each insertion.

    Every suffix of a sequence maps a sample's membership bit b to f(b) with f in {0, 1, identity}, so the
    effect of inserting ``op C_k`` before step j is linear in C_k: two matrix-vector products per
    position score every candidate and op at once.
    """
    labels = np.asarray(labels, bool)
    for _ in range(rounds):
        if not steps or len(steps) >= max_steps or (stop is not None and stop()):
            break
        final = _apply(C, steps)
        wrong = (final != labels).astype(np.float32)
        w = weight.astype(np.float32)
        suffix = suffix_maps(C, steps)
        used = _blocked(steps, groups)
        best = (penalty, None)
        for j in range(len(steps) + 1):
            g0, g1 = suffix[j]
            v1 = w * ((g1 != labels).astype(np.float32) - wrong)
            v0 = w * ((g0 != labels).astype(np.float32) - wrong)
            d_union = Cf @ v1
            options = [("union", np.where(roles >= 0, -d_union, -np.inf))]
            if j > 0:
                d_diff = Cf @ v0
                options.append(("difference", np.where(roles <= 0, -d_diff, -np.inf)))
                if intersection:
                    options.append(("intersection", np.where(roles >= 0, -(float(v0.sum()) - d_diff), -np.inf)))
            for op, gain in options:
                if used:
                    gain[list(used)] = -np.inf
                k = int(np.argmax(gain))
                if gain[k] > best[0] + 1e-6:
                    best = (float(gain[k]), (j, op, k))
        if best[1] is None:
            break
        j, op, k = best[1]
        steps = _prune(C, labels, weight, steps[:j] + [(op, k)] + steps[j:], penalty)
    return steps


def apply_sequence_step(state, inside, step):
    """One step applied to a membership vector. Shapes: state (S,), inside (K, S) -> (S,) bool"""
    op, k = step
    if op == "union":
        return state | inside[k]
    if op == "difference":
        return state & ~inside[k]
    return state & inside[k]


def _best_moves(Cf, signed, state, roles, used, n, started, intersection):
    """The n best (op, k, gain) moves from ``state``."""
    on = state.astype(np.float32)
    in_state = Cf @ (signed * on)                      # sum of signed weights of C_k & S
    union_gain = Cf @ (signed * (1.0 - on))            # adding C_k \ S
    total_state = float(signed @ on)
    moves = []
    solid, cavity = roles >= 0, roles <= 0
    gains = {"union": np.where(solid, union_gain, -np.inf)}
    if started:
        gains["difference"] = np.where(cavity, -in_state, -np.inf)
        if intersection:
            gains["intersection"] = np.where(solid, in_state - total_state, -np.inf)
    for op, g in gains.items():
        g = g.copy()
        if used:
            g[list(used)] = -np.inf
        top = np.argsort(-g, kind="stable")[:n]
        moves.extend((op, int(k), float(g[k])) for k in top if np.isfinite(g[k]))
    moves.sort(key=lambda m: -m[2])
    return moves[:n]


def _near_duplicate(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> bool:
    """Whether two sample sets differ by less than :data:`NEAR_DUPLICATE` of the weight of their union."""
    either = float(weight[a | b].sum())
    return either > 0.0 and float(weight[a != b].sum()) < NEAR_DUPLICATE * either


def _apply(C, steps):
    return apply_sequence(C, steps)


def _error(C, labels, weight, steps):
    state = _apply(C, steps)
    return float(np.sum(weight[state != labels]))


def _objective(C, labels, weight, steps, penalty):
    return _objective_of(_apply(C, steps), labels, weight, penalty, len(steps))


def _objective_of(final, labels, weight, penalty, n_steps: int) -> float:
    """The objective of a sequence of ``n_steps`` steps whose final membership is ``final``."""
    return float(np.sum(weight[final != labels])) + penalty * n_steps


def _valid(steps):
    return bool(steps) and steps[0][0] == "union"


def _prune(C, labels, weight, steps, penalty):
    """Drop steps while the objective does not increase (latest steps tried first).

    Each trial is scored from the sequence's prefix states and suffix maps (:func:`prefix_states`,
    :func:`suffix_maps`): one pass over the samples per trial instead of a replay of the whole sequence, and the
    same final membership, hence the same objective, as the replay."""
    cur = _objective(C, labels, weight, steps, penalty)
    changed = True
    while changed and len(steps) > 1:
        changed = False
        prefix, suffix = prefix_states(C, steps), suffix_maps(C, steps)
        for i in reversed(range(len(steps))):
            trial = steps[:i] + steps[i + 1:]
            if not _valid(trial):
                continue
            f0, f1 = suffix[i + 1]
            obj = _objective_of(np.where(prefix[i], f1, f0), labels, weight, penalty, len(trial))
            if obj <= cur:
                steps, cur, changed = trial, obj, True
                break
    return steps


def _reorder(C, labels, weight, steps, penalty, max_len: int = 24, stop=None):
    """Move single steps to other positions while the objective strictly drops (until ``stop()`` says so).

    The trials of one step are scored from the prefix states and suffix maps of the sequence without it: one
    pass over the samples per trial (the same final membership as a replay of the trial sequence)."""
    if len(steps) > max_len:
        return steps
    cur = _objective(C, labels, weight, steps, penalty)
    improved = True
    while improved and not (stop is not None and stop()):
        improved = False
        for i in range(len(steps)):
            rest = steps[:i] + steps[i + 1:]
            prefix, suffix = prefix_states(C, rest), suffix_maps(C, rest)
            for j in range(len(rest) + 1):
                if j == i:
                    continue
                trial = rest[:j] + [steps[i]] + rest[j:]
                if not _valid(trial):
                    continue
                f0, f1 = suffix[j]
                final = np.where(apply_sequence_step(prefix[j], C, steps[i]), f1, f0)
                obj = _objective_of(final, labels, weight, penalty, len(trial))
                if obj < cur - 1e-9:
                    steps, cur, improved = trial, obj, True
                    break
            if improved:
                break
    return steps


def prefix_states(C, steps) -> list:
    """The membership after each prefix of ``steps``: ``[empty, after step 0, ..., after all]`` (L + 1 states)."""
    out = [np.zeros(C.shape[1], dtype=bool)]
    for st in steps:
        out.append(apply_sequence_step(out[-1], C, st))
    return out


def suffix_maps(C, steps) -> list:
    """What each suffix of ``steps`` makes of a sample's membership bit: ``out[j] = (f0, f1)``, the result of
    ``steps[j:]`` on a sample outside / inside before them (L + 1 pairs; ``out[L]`` is the identity)."""
    f0 = np.zeros(C.shape[1], dtype=bool)
    f1 = np.ones(C.shape[1], dtype=bool)
    out = [None] * (len(steps) + 1)
    out[len(steps)] = (f0, f1)
    for j in range(len(steps) - 1, -1, -1):
        op, k = steps[j]
        c = C[k]
        if op == "union":
            f0 = np.where(c, f1, f0)
        elif op == "difference":
            f1 = np.where(c, f0, f1)
        else:
            f1 = np.where(c, f1, f0)
        out[j] = (f0, f1)
    return out
