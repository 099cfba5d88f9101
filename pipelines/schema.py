"""The pipeline config schema, in plain Python: sections, stage registry keys, parameters.

A config has the top-level keys of :data:`TOP_LEVEL` and one mapping per section of
:data:`SECTIONS`. Each staged section names its stage by registry key (``stage: ransac_dbscan``);
the parameters allowed (with types, ranges and defaults) depend on that key. The ``output`` section
has no stage. Distances called ``*_frac`` are fractions of the cloud's bounding-box diagonal.

csgfit's stage registry maps the same keys to functions and builds each stage's typed settings from the
values validated here: the defaults below are the only defaults of a stage setting, and every key is read by
its stage (csgfit's test suite checks both). This module must not import csgfit.

Config format versions
    2 (current): ``segmentation.iterations`` became ``segmentation.hypotheses`` (RANSAC hypotheses per shape
    kind and round, what the detector draws; version-1 ``iterations: k`` reads as ``hypotheses: max(32, k // 5)``,
    the conversion version 1 applied); ``segmentation.cluster_eps_frac`` (a fraction of the diagonal no stage
    read) became ``segmentation.cluster_eps_factor`` (a multiple of the sample spacing, what the splitting
    uses); ``fit.refine_method`` and ``fit.fix_cylinder_spin`` are gone (one optimiser; a cylinder's spin is a
    symmetry, never a parameter); ``segmentation.min_points``, ``fit.n_points`` and ``assemble.min_gain`` now
    act. Version-1 files load: the removed keys are dropped with a warning (:data:`REMOVED_V1`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["Param", "TOP_LEVEL", "SECTIONS", "STAGES", "OUTPUT", "DEFAULT_STAGE", "VERSION", "REMOVED_V1",
           "check_value", "check_rules", "defaults", "upgrade_v1"]

_AUTO = "auto"


@dataclass(frozen=True)
class Param:
    """One parameter: ``kind`` in int | float | bool | str | list; bounds, choices, default, doc.

    ``auto=True`` also accepts the string "auto" (the stage estimates the value from the data).
    For lists, ``item`` describes each element and ``length`` the (min, max) number of elements.
    """

    kind: str
    default: Any
    doc: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    auto: bool = False
    item: "Param | None" = None
    length: tuple[int, int] | None = None


def _int(default, lo, hi, doc, **kw) -> Param:
    return Param("int", default, doc, lo, hi, **kw)


def _float(default, lo, hi, doc, **kw) -> Param:
    return Param("float", default, doc, lo, hi, **kw)


def _bool(default, doc) -> Param:
    return Param("bool", default, doc)


def _str(default, choices, doc) -> Param:
    return Param("str", default, doc, choices=tuple(choices))


_PRIMITIVE_KINDS = ("plane", "cylinder", "sphere", "cone", "torus")
_STARTS = ("regressor", "box", "cylinder", "sphere", "rounded_box")
_BODY_STARTS = ("regressor", "symmetry", "rounded_box")

TOP_LEVEL: dict[str, Param] = {
    "name": Param("str", None, "pipeline name (default: the file name without .yaml)"),
    "version": _int(2, 1, 2, "config format version (1 still loads, see the module docstring)"),
    "description": Param("str", "", "one line saying what the pipeline is for"),
}

_COMMON_PRE = {
    "target_points": _int(20000, 500, 5_000_000, "points kept after voxel down-sampling"),
    "normal_k": _int(30, 3, 200, "neighbours for normal estimation (existing normals are kept)"),
}

#: Design intent (csgfit.assemble.snap), a step of both assembly stages; sigma: the scan's noise (the estimate, or the
#: points' robust scatter about the tree when larger).
_SNAP = {
    "plane_holes": _bool(True, "round gaps in a face's points (holes whose wall the scanner barely saw) become "
                         "hole walls of the assembly"),
    "join_bores": _bool(True, "bores whose seen walls stop short of each other (a through bore drilled from both "
                        "ends, a tee's branch) are joined through the stretch the scanner could not see, where "
                        "no point lies in it and the material goes on around it"),
    "snap": _bool(True, "snap axes parallel / perpendicular / coaxial, equal radii equal and dimensions to the "
                  "grid, each only when it costs less than the noise"),
    "snap_angle_deg": _float(2.0, 0.0, 20.0, "axes within this angle become parallel / perpendicular"),
    "snap_grid": _float(_AUTO, 1e-9, 1e9, "rounding step of dimensions and positions (scan units); auto = the "
                        "largest of 1 and 5 x 10^k not above sigma / 2", auto=True),
    "snap_cost_frac": _float(0.5, 0.0, 10.0, "a snap may raise the RMS distance of a primitive's points by at "
                             "most this fraction of sigma"),
}

STAGES: dict[str, dict[str, dict[str, Param]]] = {
    "preprocess": {
        "open3d_voxel": {
            **_COMMON_PRE,
            "remove_outliers": _bool(True, "statistical outlier removal before down-sampling"),
            "outlier_neighbors": _int(20, 4, 200, "neighbours of the statistical outlier test"),
            "outlier_std": _float(2.5, 0.5, 10.0, "points beyond mean + outlier_std * std are dropped"),
        },
        "passthrough": {},
    },
    "segmentation": {
        "ransac_dbscan": {
            "shapes": Param("list", ["cylinder", "cone", "torus", "sphere", "plane"],
                            "RANSAC shape kinds, tried in this order",
                            item=_str("plane", _PRIMITIVE_KINDS, "shape kind"), length=(1, 5)),
            "distance_frac": _float(_AUTO, 1e-5, 0.1, "inlier distance; auto = 3 sigma of the noise", auto=True),
            "min_points": _int(50, 10, 1_000_000, "fewest inliers of a detected shape (and at least 0.25 % of "
                               "the points)"),
            "max_shapes": _int(30, 1, 500, "most shapes extracted"),
            "hypotheses": _int(200, 8, 100_000, "RANSAC hypotheses drawn per shape kind and round"),
            "normal_angle_deg": _float(20.0, 1.0, 89.0, "max normal deviation of an inlier (grown with the "
                                       "normals' noise, at most 45)"),
            "cluster_eps_factor": _float(2.0, 0.1, 50.0, "DBSCAN radius splitting a shape's inliers into "
                                         "connected pieces, in median 8-NN spacings (density-relative)"),
            "min_arc_deg": _float(72.0, 10.0, 360.0, "a cylinder's normals must cover this arc"),
            "min_arc_fill": _float(0.7, 0.0, 1.0, "and fill this fraction of it"),
            "snap_axes_deg": _float(6.0, 0.0, 45.0, "snap axes to dominant directions within this angle"),
        },
    },
    "fit": {
        "regpn_refine": {
            "weights": Param("str", "default", "regressor checkpoint: 'default' or a path to a .safetensors file"),
            "n_points": _int(512, 64, 8192, "points per cluster fed to the regressor (FPS resample)"),
            "multi_start": Param("list", ["regressor", "box", "cylinder"], "starting shapes for refinement",
                                 item=_str("regressor", _STARTS, "start"), length=(1, 5)),
            "refine_steps": _int(60, 0, 10_000, "refinement iterations per start (0: no refinement)"),
            "exponent_max": _float(100.0, 2.0, 1000.0, "upper bound of every exponent n (keeps boxes bounded)"),
            "body_weights": Param("str", "parts", "regressor of the part's free-form body (its symmetry m): a "
                                  "shipped name or a path to a .safetensors file; '' for none"),
            "body_starts": Param("list", ["regressor", "symmetry", "rounded_box"], "starts of the part's body: "
                                 "the body regressor's m values, the measured symmetry harmonic, the rounded box",
                                 item=_str("regressor", _BODY_STARTS, "start"), length=(1, 3)),
        },
        "templates_only": {
            "multi_start": Param("list", ["box", "cylinder", "sphere"], "template shapes to fit",
                                 item=_str("box", _STARTS[1:], "start"), length=(1, 4)),
            "refine_steps": _int(40, 0, 10_000, "refinement iterations per template"),
            "exponent_max": _float(100.0, 2.0, 1000.0, "upper bound of every exponent n"),
        },
    },
    "assemble": {
        "greedy_labelled": {
            "epsilon_frac": _float(_AUTO, 1e-5, 0.2, "offset of labelled samples p +- eps n; auto = 3 sigma, "
                                   "capped at half the wall thickness", auto=True),
            "n_volume_samples": _int(20000, 0, 2_000_000, "uniform box samples labelled by normal votes"),
            "max_primitives": _int(16, 1, 256, "largest tree"),
            "size_penalty": _float(0.001, 0.0, 1.0, "objective cost per primitive"),
            "min_gain": _float(0.0, 0.0, 1.0, "a search step counts as progress only when it lowers the "
                               "objective by more than this fraction of the surface samples' weight"),
            **_SNAP,
        },
        "beam_labelled": {
            "epsilon_frac": _float(_AUTO, 1e-5, 0.2, "as greedy_labelled", auto=True),
            "n_volume_samples": _int(20000, 0, 2_000_000, "as greedy_labelled"),
            "max_primitives": _int(16, 1, 256, "largest tree"),
            "size_penalty": _float(0.001, 0.0, 1.0, "objective cost per primitive"),
            "min_gain": _float(0.0, 0.0, 1.0, "as greedy_labelled"),
            "beam_width": _int(4, 1, 64, "trees kept per search step"),
            "split_components": _bool(True, "search each connected part of the overlap graph alone"),
            **_SNAP,
        },
    },
}

OUTPUT: dict[str, Param] = {
    "mesh_resolution": Param("list", [128, 64], "[n_theta, n_phi] mesh grid per primitive; "
                             "n_theta % 8 == 0 and n_phi % 4 == 0 (corner-aligned)",
                             item=_int(64, 8, 2048, "grid count"), length=(2, 2)),
    "check_against_scan": _bool(True, "measure the result against the scan (coverage, cd)"),
    "coverage_frac": _float(0.01, 1e-5, 0.5, "coverage threshold"),
    "poor_retries": _int(3, 0, 16, "a fit whose verdict is poor or fallback runs segmentation, fit and assembly "
                         "again with this many other seeds (derived from the seed), while the time budget holds a whole "
                         "try and until one is good; the one nearest the scan (cd_seen) is returned; 0: never"),
    "time_budget": _float(20.0, 0.0, 86400.0, "seconds a fit may take (reading and checks included, the "
                          "outputs' writing not): the retries start only while a whole try fits, the tree search "
                          "stops at the end with the best tree so far; 0: no limit. A budget that does not run "
                          "out changes nothing (same seed, same tree.json)"),
}

#: Sections in file order; each staged one maps stage keys to parameters.
SECTIONS: tuple[str, ...] = ("preprocess", "segmentation", "fit", "assemble", "output")
#: Stage used when a section omits ``stage`` or is missing.
DEFAULT_STAGE: dict[str, str] = {"preprocess": "open3d_voxel", "segmentation": "ransac_dbscan",
                                 "fit": "regpn_refine", "assemble": "greedy_labelled"}


#: Current config format version.
VERSION = 2
#: Keys of version-1 configs that version 2 dropped, with why (loading a version-1 file drops them with a warning).
REMOVED_V1: dict[str, str] = {
    "segmentation.cluster_eps_frac": "no stage read it; the splitting radius is segmentation.cluster_eps_factor",
    "fit.refine_method": "least squares is the only refinement",
    "fit.fix_cylinder_spin": "a cylinder's spin is never a parameter",
    "assemble.min_gain": "version 1 never applied it; version 2 applies it, so it is not carried over",
}


def defaults(section: str, stage: str | None = None) -> dict[str, Any]:
    """The default value of every parameter of one stage (or of the ``output`` section when ``stage`` is None).

    Lists come back as tuples (the frozen form a stage's settings hold).
    """
    spec = OUTPUT if section == "output" else STAGES[section][stage or DEFAULT_STAGE[section]]
    return {k: tuple(p.default) if isinstance(p.default, list) else p.default for k, p in spec.items()}


def upgrade_v1(data: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """A version-1 config mapping in the version-2 layout and the keys dropped on the way."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    dropped = []
    for dotted in REMOVED_V1:
        section, _, key = dotted.partition(".")
        if isinstance(out.get(section), dict) and key in out[section]:
            del out[section][key]
            dropped.append(dotted)
    seg = out.get("segmentation")
    if isinstance(seg, dict) and "iterations" in seg:
        it = seg.pop("iterations")
        seg["hypotheses"] = max(32, int(it) // 5) if isinstance(it, int) and not isinstance(it, bool) else it
    out["version"] = VERSION
    return out, dropped


def check_value(p: Param, value: Any, where: str) -> Any:
    """Return ``value`` converted to the parameter's type, or raise ValueError with a one-line message."""
    if p.auto and value == _AUTO:
        return _AUTO
    if p.kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if p.kind in ("int", "float"):
        return _check_number(p, value, where)
    if p.kind == "str":
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        if p.choices is not None and value not in p.choices:
            raise ValueError(f"{where} must be one of {', '.join(p.choices)}, got {value!r}")
        return value
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{where} must be a list, got {value!r}")
    lo, hi = p.length or (0, math.inf)
    if not lo <= len(value) <= hi:
        want = f"{lo}" if lo == hi else f"{lo} to {hi}"
        raise ValueError(f"{where} must have {want} items, got {len(value)}")
    return [check_value(p.item, v, f"{where}[{i}]") for i, v in enumerate(value)]


def _check_number(p: Param, value: Any, where: str) -> Any:
    want = "an integer" if p.kind == "int" else "a number"
    rng = f" in [{p.lo:g}, {p.hi:g}]" if p.lo is not None else ""
    auto = " or 'auto'" if p.auto else ""
    ok_type = isinstance(value, int) if p.kind == "int" else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type:
        raise ValueError(f"{where} must be {want}{rng}{auto}, got {value!r}")
    v = int(value) if p.kind == "int" else float(value)
    if not math.isfinite(v) or (p.lo is not None and v < p.lo) or (p.hi is not None and v > p.hi):
        raise ValueError(f"{where} must be {want}{rng}{auto}, got {value!r}")
    return v


def check_rules(section: str, values: dict[str, Any], where: str) -> None:
    """Checks across one section's values (after :func:`check_value`); ValueError on failure."""
    if section == "output":
        n_theta, n_phi = values["mesh_resolution"]
        if n_theta % 8 or n_phi % 4:
            raise ValueError(f"{where}.mesh_resolution must be [n_theta, n_phi] with n_theta % 8 == 0 and "
                             f"n_phi % 4 == 0 (corner-aligned grids), got {[n_theta, n_phi]}")
