"""The public Python API: ``fit_primitives(cloud) -> CSGFit``.

    >>> from csgfit import fit_primitives
    >>> fit = fit_primitives("scan.ply", seed=0)
    >>> fit.metrics["cd"], fit.metrics["n_prims"]
    >>> fit.save("tree.json"); fit.to_mesh().export("part.stl")
"""
from __future__ import annotations

import os
from dataclasses import replace
from typing import Any, Callable

import numpy as np

from regpn.threads import thread_limit

from .exceptions import ConfigError, FitWarning, ParameterError
from .geometry import diagonal

__all__ = ["fit_primitives", "CSGFit", "local_origin"]


class CSGFit:
    """The result of :func:`fit_primitives`: a CSG tree of supershape primitives fitted to a scan.

    Attributes
    ----------
    tree : csgfit.csg.tree.CSGTree
    metrics : dict
        ``cd`` (symmetric mean distance to the scan / scan diagonal), ``coverage`` (fraction of scan points
        within ``coverage_frac`` x diagonal of the surface), ``n_prims``, ``valid`` (non-empty watertight
        manifold), ``fallback`` (False, or "convex_hull" when no tree could be built), ``label_error``,
        ``n_candidates``, ``snaps`` (design-intent snaps kept) and ``design_intent`` (every snap with its cost,
        the grid and sigma: :meth:`csgfit.assemble.snap.SnapResult.report`; None when snapping is off).
    timings : dict
        Seconds per stage (preprocess, segmentation, fit, assemble) and in total.
    pipeline : pipelines.PipelineConfig
    seed : int
    input : csgfit.csg.serialize.InputSummary
    origin : ndarray (3,)
        The pipeline's origin in the input's coordinates (:func:`local_origin`; zeros unless the scan lies far
        from the origin). ``tree`` and :meth:`to_mesh` are in the input's coordinates; ``details`` (the stages'
        outputs, e.g. ``details.segmentation.points``) are in the pipeline's, i.e. minus ``origin``.
    """

    def __init__(self, tree, *, metrics: dict, timings: dict, pipeline, seed: int, input, mesh=None,
                 details: Any = None, origin=None) -> None:
        self.tree = tree
        self.origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
        self.metrics = dict(metrics)
        self.timings = dict(timings)
        self.pipeline = pipeline
        self.seed = int(seed)
        self.input = input
        self.details = details
        self._mesh = mesh

    @property
    def scan_points(self) -> np.ndarray | None:
        """The preprocessed scan points the fit was checked against, in the input's coordinates (the stages'
        ``details.segmentation.points`` plus ``origin``); None without ``details``. Shapes: -> (N, 3)"""
        if self.details is None:
            return None
        return self.details.segmentation.points + self.origin

    @property
    def primitives(self) -> list:
        """The tree's primitives in pre-order."""
        return list(self.tree.primitives())

    @property
    def mesh_resolution(self) -> tuple[int, int]:
        res = self.pipeline.output.to_dict().get("mesh_resolution", [128, 64]) if self.pipeline else [128, 64]
        return int(res[0]), int(res[1])

    def to_mesh(self):
        """The evaluated solid as a ``trimesh.Trimesh`` (a copy; watertight)."""
        if self._mesh is None:
            from .csg.evaluate import mesh_of

            n_theta, n_phi = self.mesh_resolution
            self._mesh = mesh_of(self.tree, n_theta=n_theta, n_phi=n_phi)
        return self._mesh.copy()

    def to_open3d(self):
        """The evaluated solid as an ``open3d.geometry.TriangleMesh`` with vertex normals."""
        import open3d as o3d

        m = self.to_mesh()
        out = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(m.vertices, np.float64)),
                                        o3d.utility.Vector3iVector(np.asarray(m.faces, np.int32)))
        out.compute_vertex_normals()
        return out

    def _doc_kwargs(self) -> dict:
        return {"input": self.input, "metrics": self.metrics, "pipeline": self.pipeline, "seed": self.seed}

    def to_json(self) -> str:
        """tree.json text (schema-valid, byte-identical for identical runs)."""
        from .csg.serialize import dumps_tree_json

        return dumps_tree_json(self.tree, **self._doc_kwargs())

    def to_step(self, path: str | os.PathLike, **kwargs):
        """Write the tree as a STEP file of exact B-rep solids (OpenCASCADE, the ``cad`` extra); returns the path.

        ``kwargs`` go to :func:`csgfit.exchange.step.export_step` (``freeform="bspline"`` or ``"faceted"``)."""
        from .exchange.step import export_step

        n_theta, n_phi = self.mesh_resolution
        return export_step(self.tree, path, **{"n_theta": n_theta, "n_phi": n_phi, **kwargs})

    def to_script(self, path: str | os.PathLike):
        """Write the tree as a build123d script that rebuilds the solid (dimensions and patterns in variables;
        :mod:`csgfit.exchange.script`); returns the path."""
        from .exchange.script import export_script

        return export_script(self.tree, path, fit_volume=float(self.to_mesh().volume))

    def to_report(self, path: str | os.PathLike, *, units: str | None = None, warnings=(),
                  timings: bool = False):
        """Write a self-contained HTML report of the fit (verdict, pictures, tree, metrics) atomically; returns
        the path. ``units``: the scan's unit ("mm") when known; ``warnings``: messages to show with the verdict;
        ``timings``: include the seconds per stage (then reruns differ; without them the same input and seed
        give a byte-identical page). See :mod:`csgfit.report.html`."""
        from .report.html import write_report

        return write_report(self, path, units=units, warnings=warnings, timings=timings)

    def save(self, path: str | os.PathLike):
        """Write tree.json atomically; returns the path."""
        from .csg.serialize import write_tree_json

        return write_tree_json(path, self.tree, **self._doc_kwargs())

    def __repr__(self) -> str:
        cd = self.metrics.get("cd")
        cd_s = f"{cd:.4g}" if isinstance(cd, float) else str(cd)
        return f"CSGFit({self.tree.n_primitives} primitives, cd={cd_s}, pipeline={getattr(self.pipeline, 'name', None)!r})"


def fit_primitives(cloud, *, pipeline: Any = "default", seed: int = 0, threads: int | None = None,
                   progress: Callable | None = None, time_budget: float | None = None, **overrides) -> CSGFit:
    """Fit a CSG tree of supershape primitives to a point cloud.

    Parameters
    ----------
    cloud : path (.ply, .pcd, .xyz, .npy ...), ndarray (N, 3) or (N, 6) (points + normals),
        ``open3d.geometry.PointCloud`` or :class:`csgfit.exchange.io.Cloud`.
    pipeline : name of a built-in pipeline ("default", "fast", "industrial"), a YAML path, or a
        ``pipelines.PipelineConfig``.
    seed : every random choice is seeded from it; the same seed gives a byte-identical tree.json.
    threads : limit the compute threads (BLAS / OpenMP / torch) during the call.
    progress : ``progress(section, key, index, total, seconds)``; ``seconds`` is None when a stage starts.
    time_budget : seconds the call may take (None: the pipeline's ``output.time_budget``, 20 s by default; 0: no
        limit). When they run out the best checked tree so far is returned, ``metrics["time_budget"]`` says what was
        cut short and a :class:`~csgfit.exceptions.FitWarning` says so; a budget that does not run out changes
        nothing (:mod:`csgfit.budget`).
    **overrides : pipeline values by dotted key, e.g. ``**{"assemble.size_penalty": 0.002}``, or with
        ``__`` instead of the dot (``assemble__size_penalty=0.002``).

    Returns
    -------
    CSGFit

    Raises
    ------
    InputFileError, InvalidCloudError, EmptyCloudError
        Unreadable or unusable cloud.
    ConfigError
        Unknown pipeline or invalid override.
    ParameterError
        Invalid ``seed``, ``threads`` or ``time_budget``.
    """
    import time
    import warnings

    from .budget import fit_budget
    from .csg.serialize import InputSummary
    from .exchange.io import read_cloud
    from .exchange.validation import check_cloud
    from .stages import output_config

    t0 = time.perf_counter()
    _check_seed_and_threads(seed, threads)
    if time_budget is not None:
        overrides = {**overrides, "output.time_budget": _checked_budget(time_budget)}
    cfg = load_pipeline(pipeline, overrides)
    with fit_budget(output_config(cfg).time_budget) as budget:
        c = read_cloud(cloud)
        points, normals = check_cloud(c.points, c.normals, name=os.path.basename(str(c.source)))
        origin = local_origin(points)
        chain, result, best, notes = _run_chain(cfg, points - origin if origin.any() else points, normals,
                                                int(seed), threads, progress)
        out, check, retried, messages, attempts, extra, offered = best
        for message in messages:  # the kept attempt's only
            warnings.warn(message, FitWarning, stacklevel=2)
        build = out.build
        metrics = _metrics(build, out.segmentation.points, chain.output, check, retried)
    if attempts:
        metrics["attempts"] = attempts
    if notes:  # what a stage went on without, and why, on any of the seeds tried
        metrics["notes"] = list(notes)
    if budget.report() is not None:  # only when it ran out: else nothing of the clock reaches tree.json
        metrics["time_budget"] = budget.report()
        warnings.warn(budget.message(), FitWarning, stacklevel=2)
    metrics["body"] = _body_metrics(offered, build.tree)  # what was offered, also when not kept
    timings = dict(result.timings)
    for section, seconds in extra.items():  # the poor fit's other seeds, stage by stage
        timings[section] = timings.get(section, 0.0) + seconds
    timings["total"] = time.perf_counter() - t0
    file = c.source if isinstance(cloud, (str, os.PathLike)) else None
    tree, mesh = build.tree, build.mesh
    if origin.any():  # back to the input's coordinates (the mesh in float64, moved after the booleans)
        tree = tree.map_primitives(lambda p: replace(p, translation=p.translation + origin))
        mesh = None if mesh is None else mesh.copy().apply_translation(origin)
    return CSGFit(tree, metrics=metrics, timings=timings, pipeline=cfg, seed=int(seed),
                  input=InputSummary.from_points(points, file), mesh=mesh, details=out, origin=origin)


def _check_seed_and_threads(seed, threads) -> None:
    """ParameterError unless ``seed`` is an integer >= 0 and ``threads`` None or an integer >= 1 (not a bool)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer))
                                or threads < 1):
        raise ParameterError(f"threads must be an integer >= 1, got {threads!r}")


def _checked_budget(seconds) -> float:
    """``time_budget`` as a float >= 0 (0: no limit); ParameterError otherwise (also for NaN, inf and bools)."""
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float, np.integer, np.floating)) or \
            not np.isfinite(seconds) or seconds < 0:
        raise ParameterError(f"time_budget must be a number of seconds >= 0 (0: no limit), got {seconds!r}")
    return float(seconds)


def _run_chain(cfg, points, normals, seed: int, threads, progress):
    """The pipeline's stages on the (local) points, guarded and retried with other seeds when poor
    (:func:`_guarded`, :func:`_best_of_seeds`), within ``threads``: (the chain, the first run's result, what
    :func:`_best_of_seeds` returns, the notes of every stage run)."""
    from .budget import current as current_budget
    from .notes import collecting_notes
    from .stages import ChainResult, ScanInput, build_chain

    # torch's pool is not ours to set: no stage runs torch (the shipped weights run in numpy, regpn.runtime), and a
    # torch regressor of a user's checkpoint holds its forward pass to one thread itself
    with thread_limit(threads, torch=False), collecting_notes() as notes:
        chain = build_chain(cfg)
        head = chain.run(ScanInput(points, normals), seed=seed, progress=progress, stop=2)
        head, capture = _captured(chain, head, seed, progress)
        quick = _completed_at_once(chain, head, capture, seed)
        if quick is not None:  # one primitive is the whole capture: no fit, no assembly
            return chain, quick[0], (*quick[1], None, {}, ()), notes
        budget = current_budget()
        t_try = budget.now()
        on_object = capture[0] if capture is not None and capture[0][1] is not None else None
        result = _fit_and_assemble(chain, head.output, seed, progress, on_object)
        result = ChainResult(result.output, {**{k: v for k, v in head.timings.items() if k != "total"},
                                             **result.timings})
        result.timings["total"] = sum(v for k, v in result.timings.items() if k != "total")
        guarded = _guarded(chain, result.output, seed,
                           reassemble=not _completes(capture, result.output.segmentation))
        # what a retry would cost: this try's segmentation, fit, assembly and checks
        try_seconds = budget.now() - t_try + head.timings.get("segmentation", 0.0)
        completed = _completed(chain, result.output, guarded, capture, seed,
                               head.output.segmentation.points[capture[0][0]] if capture is not None else None)
        if completed is not None:  # one primitive completes the capture better: no other seeds to try
            best = (*completed, None, {}, result.output.fits)
        else:
            best = _best_of_seeds(chain, result.output, guarded, seed, progress, try_seconds,
                                  on_object=on_object is not None)
    return chain, result, best, notes


def _tried_completions(capture) -> list:
    """The completions :func:`_completed` tries on a capture (:func:`_capture`): the first two that explain
    :data:`~csgfit.assemble.completion.MIN_EXPLAINED` of its points; [] for any other cloud."""
    from .assemble.completion import MIN_EXPLAINED

    return [] if capture is None else [c for c in capture[1][:2] if c.explained >= MIN_EXPLAINED]


def _completes(capture, seg) -> bool:
    """Whether one of :func:`_tried_completions` is ``partial`` by its own measure
    (:func:`csgfit.assemble.completion.completion_verdict` on ``seg``, the segmentation :func:`_completed` judges
    it on: it explains 75 % of the cloud within 1 % of the diagonal on average). A wild first tree of such a capture
    is not assembled again without its free shapes: on the real captures that second assembly took 2-6 s and fell
    back to the hull every time, and the completion replaced the hull."""
    from .assemble.completion import completion_verdict

    diag = diagonal(seg.points)
    return any(completion_verdict(c.explained, c.distance / diag) == "partial" for c in _tried_completions(capture))


def _captured(chain, head, seed: int, progress):
    """The segmentation (``head``: the chain run up to it) and :func:`_capture` of a cloud, with a capture's floor
    kept only under a camera at the origin (:func:`_from_camera`), and a one-view capture whose object faces away
    from its camera in places (:func:`_seen_from_origin`) segmented again with its normals turned towards the
    camera and trusted (no ray-parity vote, which an open view misleads). Returns (head, capture)."""
    from .stages import ChainResult, Preprocessed

    capture = _capture(chain, head.output.segmentation)
    if capture is not None and not _from_camera(head.output.segmentation, capture[0]):
        capture = (capture[0][0], None), capture[1]  # a plane under it, but no camera over that plane
    if capture is None or not _seen_from_origin(head.output.segmentation, capture[0]):
        return head, capture
    pre = head.output.pre
    facing = np.where(np.sum(pre.normals * -pre.points, axis=1) < 0.0, -1.0, 1.0)[:, None]
    pre = replace(pre, normals=pre.normals * facing, normals_estimated=False)
    again = chain.run(Preprocessed(pre), seed=seed, progress=progress, start=1, stop=2)
    timings = {**head.timings, "segmentation": head.timings.get("segmentation", 0.0) +
               again.timings.get("segmentation", 0.0)}
    return ChainResult(again.output, timings), _capture(chain, again.output.segmentation)


#: A capture's object whose normals face its camera (the origin of the camera frame) less often than this has
#: normals the orientation got wrong in places.
MIN_FACING_CAMERA = 0.8


def _from_camera(seg, obj) -> bool:
    """Whether a one-sided capture with a support plane (``obj``: its object's indices and that plane) is in its
    camera's frame, as a depth camera's clouds are: the origin (the camera) lies on the object's side of the plane
    and at least a diagonal of the cloud away from it. Only then is the plane a floor to take away before the
    fit (a plate with a large boss seen from above has the same geometry, but no camera at the origin)."""
    idx, support = obj
    if support is None or len(idx) < 10:
        return False
    P = seg.points
    diag = diagonal(P)
    return -float(support[1]) > 0.0 and float(np.linalg.norm(P.mean(0))) >= diag


def _seen_from_origin(seg, obj) -> bool:
    """Whether a capture in its camera's frame (:func:`_from_camera`) is one view from the origin
    (:func:`csgfit.assemble.completion.occluded_share` below :data:`~csgfit.assemble.completion.MAX_OCCLUDED`)
    with normals that face away from the camera on part of its object: fewer than :data:`MIN_FACING_CAMERA` of
    the object's normals face the origin, where a surface seen in one view faces the camera everywhere."""
    from .assemble.completion import MAX_OCCLUDED, occluded_share

    idx, support = obj
    if support is None or len(idx) < 10:
        return False
    P, N = seg.points[idx], seg.normals[idx]
    if float(np.mean(np.sum(N * -P, axis=1) > 0.0)) >= MIN_FACING_CAMERA:
        return False
    pre = getattr(seg, "preprocessed", None)
    return occluded_share(seg.points, None if pre is None else pre.spacing) < MAX_OCCLUDED


def _fit_and_assemble(chain, segmented, seed: int, progress, on_object=None, label: str = "", fits=None):
    """The fit and assembly stages on a segmentation (a ChainResult). ``on_object``: for a one-sided capture that
    stands on a plane, (the object's point indices, the support plane) of
    :func:`csgfit.assemble.completion.object_points`: the stages then see the object's points alone
    (:func:`csgfit.assemble.completion.without_support`: no floor, no neighbours' remnants) and the tree is cut at
    the support plane (:func:`_on_floor`), which closes the bottom the camera did not see. ``fits``: the fitted
    shapes of an earlier try of the same segmentation: only the assembly runs."""
    from .assemble.completion import without_support
    from .stages import ChainResult, Fitted, Segmented

    def run(data):
        if fits is None:
            return chain.run(data, seed=seed, progress=progress, start=2, label=label)
        return chain.run(Fitted(data.pre, data.segmentation, tuple(fits)), seed=seed, progress=progress, start=3,
                         label=label)

    if on_object is None:
        return run(segmented)
    idx, support = on_object
    seg = segmented.segmentation
    res = run(Segmented(segmented.pre, without_support(seg, idx)))
    return ChainResult(_on_floor(res.output, _support_info(support, seg, idx), chain.output), res.timings)


def _support_info(support, seg, idx) -> dict:
    """``metrics["support_plane"]`` of a capture's object (``idx``: its indices into ``seg.points``) standing on
    ``support`` (unit normal, offset): the plane and how many points were set aside with it."""
    return {"normal": [float(v) for v in support[0]], "offset": float(support[1]),
            "points_removed": int(len(seg.points) - len(idx))}


def _on_floor(out, info, output):
    """An assembly of a capture's object (``info``: its support plane, :func:`_fit_and_assemble`'s) with
    ``metrics["support_plane"]`` and its tree cut at that plane where it reaches below it (``"cut"``); the hull
    stand-in and trees above the plane keep their tree."""
    from .assemble.build import chamfer_to_scan
    from .assemble.completion import clipped_at_support
    from .csg.evaluate import mesh_of

    m = out.build.metrics
    info = {**info, "cut": False}
    P = out.segmentation.points
    tree, cut = (out.build.tree, False) if m.get("fallback") else clipped_at_support(
        out.build.tree, (np.asarray(info["normal"]), info["offset"]), P, 2.0 * float(out.segmentation.eps))
    if not cut:
        return replace(out, build=replace(out.build, metrics={**m, "support_plane": info}))
    res = output.mesh_resolution
    mesh = mesh_of(tree, n_theta=int(res[0]), n_phi=int(res[1]))
    diag = diagonal(P)
    metrics = {**m, "n_prims": int(tree.n_primitives), "cd_scan": chamfer_to_scan(mesh, P) / diag,
               "support_plane": {**info, "cut": True}}
    return replace(out, build=replace(out.build, tree=tree, mesh=mesh, metrics=metrics))


def local_origin(points) -> np.ndarray:
    """Where the pipeline puts its origin: the bounding-box centre rounded to a multiple of 10^k >= 10 x the
    diagonal, so a part near the origin (within about 5 diagonals) keeps its coordinates (0, 0, 0 is returned)
    and one far from it (a scan in a cell's or a site's frame, coordinates of 1e6 mm on a 100 mm part) is fitted
    in small coordinates, where float32 stages (ray casting, the scan's KD samples) keep their precision.

    Shapes: points (N, 3) -> (3,)
    """
    P = np.asarray(points, dtype=np.float64)
    lo, hi = P.min(0), P.max(0)
    diag = float(np.linalg.norm(hi - lo))
    q = 10.0 ** np.ceil(np.log10(max(10.0 * diag, 1e-300)))
    return np.round(0.5 * (lo + hi) / q) * q + 0.0  # + 0.0: no negative zeros


def load_pipeline(pipeline: Any, overrides: dict | None = None):
    """A validated ``pipelines.PipelineConfig`` with ``overrides``; errors become :class:`ConfigError`."""
    import pipelines

    try:
        cfg = pipelines.load(pipeline)
        if overrides:
            cfg = pipelines.with_overrides(cfg, **overrides)
    except pipelines.PipelineError as exc:
        raise ConfigError(str(exc)) from None
    return cfg


def _metrics(build, points, output, check, retried: bool) -> dict:
    from .assemble.guard import verdict
    from .csg.evaluate import is_solid

    mesh = build.mesh
    m = build.metrics
    valid = is_solid(mesh)
    coverage = _coverage(points, mesh, output)
    fallback = m.get("fallback", False)
    return {
        "cd": m.get("cd_scan"), "coverage": coverage, "n_prims": int(build.tree.n_primitives), "valid": valid,
        "fallback": fallback, "label_error": m.get("label_error"), "n_candidates": m.get("n_candidates"),
        "n_holes": m.get("n_holes"), "n_bore_joins": m.get("n_bore_joins"),
        "scan_to_fit": None if check is None else check.scan_to_fit,
        "cd_seen": None if check is None else check.fit_cd,
        "cd_hull": None if check is None else check.hull_cd,
        "seen": None if check is None else check.seen,
        "surface_to_scan": None if check is None else check.open_extra,
        "surface_to_scan_limit": None if check is None else check.extra_limit,
        "surface_unsupported": None if check is None else check.unsupported,
        "reach": None if check is None else check.reach,
        "retried": retried,
        "verdict": m["completion"]["verdict"] if m.get("completion") else verdict(check, coverage, fallback),
        "snaps": m.get("snaps", 0), "design_intent": m.get("design_intent"),
        "patterns": [{k: p[k] for k in ("kind", "count", "shape", "slots", "completed", "description") if k in p}
                     for _, p in build.tree.patterns()],
        **({"completion": m["completion"]} if m.get("completion") else {}),
        **({"support_plane": m["support_plane"]} if m.get("support_plane") else {}),
    }


def retry_seed(seed: int, attempt: int) -> int:
    """The seed of a poor fit's ``attempt``-th other try (1, 2, ...), derived from the fit's ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(attempt)]).generate_state(1)[0])


def _best_of_seeds(chain, first, guarded, seed: int, progress, try_seconds: float = 0.0, on_object: bool = False):
    """A fit whose verdict is poor or fallback runs segmentation, fit and assembly again with up to
    ``output.poor_retries`` other seeds (:func:`retry_seed`; the preprocessing does not depend on the seed), each
    through :func:`_guarded`; the one nearest the scan by the guard's seen-side distance ``cd_seen`` is kept, a
    fitted tree before the hull. RANSAC's draws decide which faces are found first, and on some parts that decides
    the tree: InverseCSG 127 from six clean views measured CD 0.0095 / 0.0080 / 0.0076 / 0.0029 with seeds 0-3, and
    cd_seen (0.0087 / 0.0072 / 0.0070 / 0.0022) ranks them as the ground truth does. Good and partial fits are
    returned as they are.

    The retries stop at the first good or partial one; a retry starts only while the fit's time budget
    (:mod:`csgfit.budget`) still holds a whole try (``try_seconds``: what the first try's segmentation, fit,
    assembly and checks took); a retry whose segmentation equals an earlier try's (the same segments, of the same
    kinds, over the same points) reuses that try's fitted shapes and only assembles them anew (the assembly's own
    draws, its labelled samples, still differ by seed and decide some trees).

    Returns (Assembled, FitCheck, retried, warning messages, attempts, extra seconds per stage, the fits its
    fit stage offered); attempts: None, or one ``{"seed", "cd_seen", "verdict"}`` per try with ``"kept"`` on the
    returned one, and ``"fits_of"``: the seed whose fitted shapes a retry reused)."""
    from .budget import current as current_budget
    from .stages import Preprocessed

    out, check, retried, messages = guarded
    output = chain.output
    if not output.check_against_scan or output.poor_retries <= 0 or check is None:
        return (*guarded, None, {}, first.fits)
    v = _verdict_of(out, check, output)
    if v not in ("poor", "fallback"):
        return (*guarded, None, {}, first.fits)
    budget = current_budget()
    rank = lambda o, c: (bool(o.build.metrics.get("fallback")), c.fit_cd)  # noqa: E731
    attempts = [{"seed": seed, "cd_seen": check.fit_cd, "verdict": v}]
    best, best_i, offered = guarded, 0, first.fits
    extra: dict = {}
    seen = [(seed, _segmentation_key(first.segmentation), first.fits)]
    n, pre = int(output.poor_retries), Preprocessed(first.pre)
    for i in range(1, n + 1):
        if not budget.fits(try_seconds, "the retries with other seeds"):
            break
        s = retry_seed(seed, i)
        label = f", seed {s} ({i}/{n})"
        head = chain.run(pre, seed=s, progress=progress, start=1, stop=2, label=label)
        key = _segmentation_key(head.output.segmentation)
        same = next(((s0, f0) for s0, k0, f0 in seen if k0 == key), None)
        extra["segmentation"] = extra.get("segmentation", 0.0) + head.timings.get("segmentation", 0.0)
        obj = None
        if on_object:  # a capture on a floor: this segmentation's own object and floor
            from .assemble.completion import object_points

            obj = object_points(head.output.segmentation)
            obj = obj if _from_camera(head.output.segmentation, obj) else None
        # the same segments as an earlier try: its fitted shapes again, only the assembly draws anew
        res = _fit_and_assemble(chain, head.output, s, progress, obj, label,
                                fits=None if same is None else same[1])
        if same is None:
            seen.append((s, key, res.output.fits))
        for section, seconds in res.timings.items():
            if section != "total":
                extra[section] = extra.get(section, 0.0) + seconds
        again = _guarded(chain, res.output, s)
        v2 = _verdict_of(again[0], again[1], output)
        attempts.append({"seed": s, "cd_seen": again[1].fit_cd, "verdict": v2,
                         **({} if same is None else {"fits_of": same[0]})})
        if rank(again[0], again[1]) < rank(best[0], best[1]):
            best, best_i, offered = again, len(attempts) - 1, res.output.fits
        if v2 not in ("poor", "fallback"):  # a good or partial one: no further seeds
            break
    attempts[best_i]["kept"] = True
    return (*best, attempts, extra, offered)


def _segmentation_key(seg) -> tuple:
    """What makes two segmentations the same for the later stages: each segment's kind and points (the labels
    follow from them)."""
    return tuple((s.kind, np.asarray(s.indices).tobytes()) for s in seg.segments)


def _verdict_of(out, check, output) -> str:
    """:func:`csgfit.assemble.guard.verdict` of an assembly, with the coverage :func:`_metrics` reports."""
    from .assemble.guard import verdict

    cov = _coverage(out.segmentation.points, out.build.mesh, output)
    return verdict(check, cov, out.build.metrics.get("fallback", False))


def _coverage(points, mesh, output) -> float | None:
    """Share of the scan points near the solid (None when the output section does not check, or no valid solid)."""
    from .csg.evaluate import is_solid
    from .metrics import coverage as coverage_of

    if not (output.check_against_scan and is_solid(mesh)):
        return None
    return coverage_of(points, mesh, frac=output.coverage_frac)


def _body_metrics(fits, tree) -> dict | None:
    """What decided the part's free-form body (None when none was offered): each offered body (``offered``:
    its points, the winning start, its m, the measured harmonic's m, the body regressor's top m values and
    probabilities), whether the tree kept one (``in_tree``) and the kept body's m."""
    offered = [f.info for f in fits if f.segment == -1 and f.info]
    if not offered:
        return None
    kept = [p for p in tree.primitives() if p.name == "body"]
    return {"offered": offered, "in_tree": bool(kept),
            "m": int(round(float(kept[0].shape[0]))) if kept and kept[0].shape is not None else None}


def _guarded(chain, out, seed: int, reassemble: bool = True):
    """Never a wild result (:mod:`csgfit.assemble.guard`): a tree that explains the scan worse than its
    convex hull, or reaches far past the scan, is assembled again without the free clusters' supershapes
    (``reassemble=False``: not; :func:`_run_chain` says so for a capture that one completed primitive explains), and
    when that is no better the hull is returned as ``fallback: "convex_hull"`` with a
    :class:`~csgfit.exceptions.FitWarning` (the returned messages: the caller warns for the attempt it keeps).
    A tree with a free-form body that puts material where nothing was
    scanned (:data:`~csgfit.assemble.guard.MAX_EXTRA_FRAC`) is assembled again without the body; the better
    of the two is kept.

    Returns (Assembled, FitCheck or None, retried, warning messages)."""
    from dataclasses import replace

    from .assemble.build import chamfer_to_scan, hull_tree
    from .assemble.guard import MAX_EXTRA_FRAC, check_fit
    from .budget import current as current_budget
    from .csg.evaluate import mesh_of
    from .stages import Fitted

    P, N = out.segmentation.points, out.segmentation.normals
    spacing = out.pre.spacing
    check = check_fit(P, out.build.mesh, seed=seed, normals=N, spacing=spacing)
    if out.build.metrics.get("fallback"):
        return out, check, False, [f"no valid CSG tree could be built; returned the fallback "
                                   f"({out.build.metrics['fallback']})"]
    def reassembled(fits):
        """The assembly again with only these fits, and its check; (None, None) when it fell back or is wild."""
        _, _, assemble, settings = chain.steps[-1]
        again = assemble(Fitted(out.pre, out.segmentation, tuple(fits)), settings, seed=seed, output=chain.output)
        if out.build.metrics.get("support_plane"):  # a capture's object: cut at its support plane again
            again = _on_floor(again, out.build.metrics["support_plane"], chain.output)
        check2 = check_fit(P, again.build.mesh, seed=seed, hull_cd=check.hull_cd, normals=N, spacing=spacing)
        return (None, None) if again.build.metrics.get("fallback") or check2.wild else (again, check2)

    extra_limit = max(MAX_EXTRA_FRAC, check.extra_limit)  # above the sampling floor (twice the spacing)
    budget = current_budget()
    if not check.wild and check.extra > extra_limit and any(f.segment == -1 for f in out.fits) and \
            any(p.name == "body" for p in out.build.tree.primitives()) and \
            not budget.expired("the assembly again without the free-form body"):
        # material where nothing was scanned, with a free-form body in the tree: the tree without the body
        again, check2 = reassembled(f for f in out.fits if f.segment != -1)
        if again is not None and check2.fit_cd < check.fit_cd:
            return again, check2, True, []
    if not check.wild:
        return out, check, False, []
    if out.fits and reassemble and not budget.expired("the assembly again without the free clusters' shapes"):
        again, check2 = reassembled(())
        if again is not None:
            return again, check2, True, []
    res = chain.output.mesh_resolution
    diag = diagonal(P)
    tree = hull_tree(P)
    mesh = mesh_of(tree, n_theta=int(res[0]), n_phi=int(res[1]))
    metrics = {**out.build.metrics, "fallback": "convex_hull", "n_prims": tree.n_primitives,
               "cd_scan": chamfer_to_scan(mesh, P) / diag, "label_error": None, "snaps": 0, "design_intent": None}
    why = (f"explained the scan worse than its convex hull (scan distance {check.fit_cd:.4f} vs "
           f"{check.hull_cd:.4f} of the diagonal)" if check.worse_than_hull else
           f"reached {check.reach:.2f} of the diagonal past the scan")
    build = replace(out.build, tree=tree, mesh=mesh, metrics=metrics)
    hull_check = check_fit(P, mesh, seed=seed, hull_cd=check.hull_cd, normals=N, spacing=spacing)
    return replace(out, build=build), hull_check, bool(out.fits), [f"the fitted tree {why}; returned the convex hull instead"]


def _capture(chain, seg):
    """For a one-sided capture (:func:`csgfit.assemble.completion.one_sidedness`), its object points (indices and
    support plane: :func:`csgfit.assemble.completion.object_points`) and its completions, best first; None for
    any other cloud, or when the output section does not check against the scan. Computed once: both the
    decision right after segmentation and the one after assembly read it."""
    from .assemble.completion import MIN_ONE_SIDED, complete, object_points, one_sidedness

    if not chain.output.check_against_scan or one_sidedness(seg.normals) < MIN_ONE_SIDED:
        return None
    obj = object_points(seg)
    return obj, complete(seg, obj)


def _completed_at_once(chain, head, capture, seed: int):
    """Right after segmentation: a one-sided capture that one completed primitive explains as a whole
    (:func:`csgfit.assemble.completion.stands_alone`) is that primitive, and the fit and assembly stages are not
    run. Returns (ChainResult, what :func:`_guarded` returns) or None."""
    from .assemble.completion import stands_alone
    from .stages import ChainResult

    if capture is None or not capture[1]:
        return None
    (idx, support), cand = capture[0], capture[1][0]
    out = head.output
    if stands_alone(cand, out.segmentation, idx):
        # judged on the object: a floor taken away is no part of it (the assembled path sees the object alone too)
        done, check = _completion_tried(cand, out, chain.output, seed, None, "not fitted",
                                        on=None if support is None else idx)
        if _sane(done, out.segmentation.points):
            if support is not None:  # the completion stands on it (its bottom is the plane): no cut
                info = {**_support_info(support, out.segmentation, idx), "cut": False}
                done = replace(done, build=replace(done.build, metrics={**done.build.metrics, "support_plane": info}))
            return ChainResult(done, dict(head.timings)), (done, check, False, [])
    return None


def _sane(done, points) -> bool:
    """A completed primitive is at most twice the cloud's size (the guard's hull test does not apply: the
    completed back is far from every scanned point by design)."""
    P = np.asarray(points)
    diag = diagonal(P)
    return float(np.linalg.norm(np.subtract(*done.build.mesh.bounds))) <= 2.0 * diag


def _completion_tried(cand, out, output, seed: int, hull_cd, replaced: str, on=None):
    """The completed primitive as an assembly of its own (tree, mesh, metrics with ``completion``) and its
    :class:`~csgfit.assemble.guard.FitCheck`, both measured on the points ``on`` (indices into the segmentation's
    points; None: all of them)."""
    from .assemble.build import BuildResult, chamfer_to_scan
    from .assemble.completion import completion_verdict
    from .assemble.guard import check_fit
    from .csg.evaluate import mesh_of
    from .stages import Assembled

    seg = out.segmentation
    P, N = (seg.points, seg.normals) if on is None else (seg.points[on], seg.normals[on])
    res = output.mesh_resolution
    tree = cand.tree()
    mesh = mesh_of(tree, n_theta=int(res[0]), n_phi=int(res[1]))
    check = check_fit(P, mesh, seed=seed, hull_cd=hull_cd, normals=N, spacing=out.pre.spacing)
    diag = diagonal(P)
    info = {"kind": cand.kind, "explained": round(cand.explained, 4), "tolerance": cand.tol,
            "assumptions": list(cand.assumptions), "replaced": replaced,
            "scan_to_fit": cand.distance / diag, "verdict": completion_verdict(cand.explained, cand.distance / diag)}
    metrics = {"fallback": False, "n_prims": int(tree.n_primitives), "completion": info, "cd_scan": chamfer_to_scan(mesh, P) / diag,
               "label_error": None, "snaps": 0, "design_intent": None}
    return Assembled(out.pre, seg, (), BuildResult(tree, mesh, metrics, {})), check


def _completed(chain, out, guarded, capture, seed: int, obj):
    """A one-sided capture (``capture``: :func:`_capture`) whose tree is poor, falls back, or lies farther from the
    scan than one completed primitive (a cylinder from its seen arc, a box from two or three seen faces:
    :func:`csgfit.assemble.completion.complete`) is that primitive, with what it assumes of the unseen side in
    ``metrics["completion"]``; judged on the scan's side only (scan -> surface), since the completed back is
    assumed, not measured. Both are judged on the object (``obj``: the capture's object points, the floor and a
    neighbour's remnant left out). Returns what :func:`_guarded` returns, or None to keep the tree."""
    from .geometry import surface_distance

    tree_out, check = guarded[0], guarded[1]
    if capture is None or check is None:
        return None
    output = chain.output
    P = out.segmentation.points
    kept = _verdict_of(tree_out, check, output)

    def near(mesh) -> float:
        return float(surface_distance(mesh, obj).mean()) if mesh is not None and len(mesh.faces) else np.inf

    tree_d = near(tree_out.build.mesh)
    best = None
    for cand in _tried_completions(capture):
        done, c2 = _completion_tried(cand, out, output, seed, check.hull_cd, kept)
        d = near(done.build.mesh)
        # a fitted tree is replaced only by a completion nearer the scan; the hull stand-in (near the scan by
        # construction, but no part) by one that is not far worse: half as far again at most
        if not _sane(done, P) or d >= (1.5 * tree_d if kept == "fallback" else tree_d):
            continue
        if best is None or d < best[2]:
            best = (done, c2, d)
    if best is None:
        return None
    return best[0], best[1], False, []
