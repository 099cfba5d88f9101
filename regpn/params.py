"""Supershape parameter layout, validation and sampling presets.

The order S = [m, n1, n2, n3, M, N1, N2, N3, a, b] is fixed here and nowhere else.
Every preset's sampling ranges live in the single table :data:`PRESET_TABLE`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Mapping, Sequence

import numpy as np

PARAM_NAMES: tuple[str, ...] = ("m", "n1", "n2", "n3", "M", "N1", "N2", "N3", "a", "b")
N_PARAMS = len(PARAM_NAMES)
IDX = {name: i for i, name in enumerate(PARAM_NAMES)}
#: Indices of the two symmetry numbers (classified, not regressed, by ``regpn_plus``).
SYMMETRY_IDX = (IDX["m"], IDX["M"])
#: Indices of the six shape exponents.
EXPONENT_IDX = tuple(IDX[p] for p in ("n1", "n2", "n3", "N1", "N2", "N3"))
#: Indices of the profile scales.
SCALE_IDX = (IDX["a"], IDX["b"])
#: Symmetry numbers are classes 1..MAX_SYMMETRY (class index = value - 1) for the presets with m, M <= 9;
#: a preset with larger ones has as many classes as its largest (:attr:`Preset.n_symmetry`).
MAX_SYMMETRY = 9


class ParameterError(ValueError):
    """An impossible supershape parameter (n <= 0, a/b <= 0, non-finite...)."""


@dataclass(frozen=True)
class SupershapeParams:
    """One supershape, S = [m, n1, n2, n3, M, N1, N2, N3, a, b] (see SUPERSHAPE.md)."""

    m: float
    n1: float
    n2: float
    n3: float
    M: float
    N1: float
    N2: float
    N3: float
    a: float = 1.0
    b: float = 1.0

    def __post_init__(self) -> None:
        validate_params(self.as_array())

    def as_array(self) -> np.ndarray:
        """Shapes: () -> (10,) float64 in the order of :data:`PARAM_NAMES`."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)

    @classmethod
    def from_array(cls, arr: Sequence[float]) -> "SupershapeParams":
        arr = np.asarray(arr, dtype=np.float64).reshape(-1)
        if arr.shape != (N_PARAMS,):
            raise ParameterError(f"expected {N_PARAMS} supershape parameters, got shape {arr.shape}")
        return cls(*[float(v) for v in arr])

    def as_dict(self) -> dict[str, float]:
        return {name: float(v) for name, v in zip(PARAM_NAMES, self.as_array())}

    @classmethod
    def from_dict(cls, d: Mapping[str, float]) -> "SupershapeParams":
        missing = [p for p in PARAM_NAMES[:8] if p not in d]
        if missing:
            raise ParameterError(f"supershape parameters missing: {', '.join(missing)}")
        return cls(**{p: float(d[p]) for p in PARAM_NAMES if p in d})


_POSITIVE = np.array(EXPONENT_IDX + SCALE_IDX)
_NON_NEGATIVE = np.array(SYMMETRY_IDX)


def validate_params(params) -> np.ndarray:
    """Check a (..., 10) parameter array; raise :class:`ParameterError` naming the bad value.

    Shapes: (..., 10) -> (..., 10) float64 (numpy). Exponents and a, b must be finite and > 0;
    m, M finite and >= 0.
    """
    arr = np.asarray(params, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != N_PARAMS:
        raise ParameterError(f"expected (..., {N_PARAMS}) supershape parameters, got shape {arr.shape}")
    # one pass for the common case (the fits call this per residual evaluation); the messages below
    if (np.isfinite(arr).all() and (arr[..., _POSITIVE] > 0).all() and (arr[..., _NON_NEGATIVE] >= 0).all()):
        return arr
    if not np.all(np.isfinite(arr)):
        bad = [PARAM_NAMES[i] for i in range(N_PARAMS) if not np.all(np.isfinite(arr[..., i]))]
        raise ParameterError(f"supershape parameter(s) not finite: {', '.join(bad)}")
    for i in EXPONENT_IDX + SCALE_IDX:
        v = arr[..., i]
        if np.any(v <= 0):
            raise ParameterError(
                f"supershape parameter {PARAM_NAMES[i]} must be > 0, got {float(np.min(v)):g}"
            )
    for i in SYMMETRY_IDX:
        if np.any(arr[..., i] < 0):
            raise ParameterError(
                f"supershape parameter {PARAM_NAMES[i]} must be >= 0, got {float(np.min(arr[..., i])):g}"
            )
    return arr


# ---------------------------------------------------------------------------------------------
# Presets. A preset is a weighted mixture of families; each family gives, per parameter, one of
#   ("int", lo, hi)      uniform integer in [lo, hi]
#   ("uniform", lo, hi)  uniform real
#   ("log", lo, hi)      log-uniform real
#   ("const", v)         fixed value
#   ("same", name)       copy of another parameter of the same object (tied exponents)
#   ("ratio", name, lo, hi, clip_lo, clip_hi)  name's value times a log-uniform factor in [lo, hi], clipped;
#                        keeps n2/n1 bounded so the radius (≈ 2^(n2/2n1) at 45°) stays sane
# plus an optional per-axis scale range applied to the sampled points (industrial only).
# ---------------------------------------------------------------------------------------------
_N_PAPER = ("uniform", 15.0, 110.0)
PRESET_TABLE: dict[str, dict] = {
    "paper": {
        "families": {
            "paper": {
                "weight": 1.0,
                "m": ("int", 1, 9), "n1": _N_PAPER, "n2": _N_PAPER, "n3": _N_PAPER,
                "M": ("int", 1, 9), "N1": _N_PAPER, "N2": _N_PAPER, "N3": _N_PAPER,
                "a": ("const", 1.0), "b": ("const", 1.0),
            }
        },
        "axis_scale": None,
    },
    "wide": {
        "families": {
            "wide": {
                "weight": 1.0,
                "m": ("int", 1, 9), "n1": ("log", 0.5, 110.0), "n2": ("ratio", "n1", 0.3, 3.0, 0.5, 110.0),
                "n3": ("ratio", "n1", 0.3, 3.0, 0.5, 110.0),
                "M": ("int", 1, 9), "N1": ("log", 0.5, 110.0), "N2": ("ratio", "N1", 0.3, 3.0, 0.5, 110.0),
                "N3": ("ratio", "N1", 0.3, 3.0, 0.5, 110.0),
                "a": ("uniform", 0.7, 1.3), "b": ("uniform", 0.7, 1.3),
            }
        },
        "axis_scale": None,
    },
    "industrial": {
        # Box-, cylinder-, sphere-, rounded- and prism-like parts; per-axis scale gives plates,
        # bars, shafts, pipes (elongated cylinders) and discs.
        "families": {
            "box": {
                "weight": 0.3,
                "m": ("const", 4), "n1": ("uniform", 40.0, 110.0), "n2": ("same", "n1"), "n3": ("same", "n1"),
                "M": ("const", 4), "N1": ("uniform", 40.0, 110.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
            "cylinder": {
                "weight": 0.3,
                "m": ("const", 4), "n1": ("const", 2.0), "n2": ("const", 2.0), "n3": ("const", 2.0),
                "M": ("const", 4), "N1": ("uniform", 40.0, 110.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
            "sphere": {
                "weight": 0.1,
                "m": ("const", 4), "n1": ("const", 2.0), "n2": ("const", 2.0), "n3": ("const", 2.0),
                "M": ("const", 4), "N1": ("const", 2.0), "N2": ("const", 2.0), "N3": ("const", 2.0),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
            "rounded": {
                "weight": 0.2,
                "m": ("const", 4), "n1": ("log", 2.5, 20.0), "n2": ("same", "n1"), "n3": ("same", "n1"),
                "M": ("const", 4), "N1": ("log", 2.5, 20.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
            "prism": {
                "weight": 0.1,
                "m": ("int", 3, 8), "n1": ("uniform", 40.0, 110.0), "n2": ("same", "n1"), "n3": ("same", "n1"),
                "M": ("const", 4), "N1": ("uniform", 40.0, 110.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
        },
        "axis_scale": (0.25, 1.0),
    },
    "parts": {
        # Free-form part bodies seen in their extrusion frame (csgfit's body hypothesis): regular polygon
        # prisms, stars, lobed / toothed discs with up to 24 sides / points / teeth and rounded rectangles;
        # flat caps (prisms, plates) or a rounded profile (domes, rounded blocks). No round sections: every m
        # draws a circle, and a circle labelled m = 4 taught the network that a 12-gon (nearly round) is 4-fold.
        "families": {
            "polygon": {
                "weight": 0.3,
                "m": ("int", 3, 24), "n1": ("log", 3.0, 100.0), "n2": ("ratio", "n1", 0.3, 1.5, 2.0, 100.0),
                "n3": ("same", "n2"),
                "M": ("const", 4), "N1": ("log", 2.5, 110.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
            "star": {
                "weight": 0.2,
                "m": ("int", 3, 12), "n1": ("log", 1.0, 4.0), "n2": ("uniform", 4.0, 12.0), "n3": ("same", "n2"),
                "M": ("const", 4), "N1": ("log", 2.5, 110.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
            "toothed": {
                "weight": 0.2,
                "m": ("int", 5, 24), "n1": ("uniform", 8.0, 40.0), "n2": ("ratio", "n1", 0.3, 0.6, 2.0, 100.0),
                "n3": ("same", "n2"),
                "M": ("const", 4), "N1": ("log", 2.5, 110.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
            "rounded": {
                "weight": 0.2,
                "m": ("const", 4), "n1": ("log", 2.5, 20.0), "n2": ("same", "n1"), "n3": ("same", "n1"),
                "M": ("const", 4), "N1": ("log", 2.5, 110.0), "N2": ("same", "N1"), "N3": ("same", "N1"),
                "a": ("const", 1.0), "b": ("const", 1.0),
            },
        },
        "axis_scale": None,
    },
}
PRESETS = tuple(PRESET_TABLE)


@dataclass(frozen=True)
class Preset:
    """A named sampling distribution over supershape parameters (see :data:`PRESET_TABLE`)."""

    name: str

    @property
    def table(self) -> dict:
        return PRESET_TABLE[self.name]

    @property
    def axis_scale(self) -> tuple[float, float] | None:
        return self.table["axis_scale"]

    def bounds(self, param: str) -> tuple[float, float]:
        """[lo, hi] of one parameter over all families (the range the benchmark data are sampled from)."""
        los, his = [], []
        for fam in self.table["families"].values():
            spec = fam[param]
            while spec[0] == "same":
                spec = fam[spec[1]]
            if spec[0] == "ratio":
                los.append(float(spec[4])); his.append(float(spec[5]))
            elif spec[0] == "const":
                los.append(float(spec[1])); his.append(float(spec[1]))
            else:
                los.append(float(spec[1])); his.append(float(spec[2]))
        return min(los), max(his)

    def bounds_array(self) -> np.ndarray:
        """Shapes: () -> (10, 2) [lo, hi] per parameter."""
        return np.array([self.bounds(p) for p in PARAM_NAMES], dtype=np.float64)

    def constant_mask(self) -> np.ndarray:
        """(10,) bool: parameters with zero range in this preset (reported as mse only)."""
        b = self.bounds_array()
        return b[:, 0] == b[:, 1]

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw n parameter vectors.

        Shapes: -> params (n, 10) float64, family index (n,) int (order of the table's families).
        """
        fams = list(self.table["families"].values())
        w = np.array([f["weight"] for f in fams], dtype=np.float64)
        fam_idx = rng.choice(len(fams), size=n, p=w / w.sum())
        out = np.empty((n, N_PARAMS), dtype=np.float64)
        for k, fam in enumerate(fams):
            sel = np.nonzero(fam_idx == k)[0]
            if sel.size == 0:
                continue
            cols: dict[str, np.ndarray] = {}
            for p in PARAM_NAMES:  # draws in fixed order -> reproducible
                spec = fam[p]
                if spec[0] == "int":
                    cols[p] = rng.integers(int(spec[1]), int(spec[2]) + 1, size=sel.size).astype(np.float64)
                elif spec[0] == "uniform":
                    cols[p] = rng.uniform(spec[1], spec[2], size=sel.size)
                elif spec[0] == "log":
                    cols[p] = np.exp(rng.uniform(np.log(spec[1]), np.log(spec[2]), size=sel.size))
                elif spec[0] == "const":
                    cols[p] = np.full(sel.size, float(spec[1]))
                elif spec[0] == "ratio":
                    f = np.exp(rng.uniform(np.log(spec[2]), np.log(spec[3]), size=sel.size))
                    cols[p] = f  # multiplied by the base parameter below
            for p in PARAM_NAMES:
                spec = fam[p]
                if spec[0] == "same":
                    cols[p] = cols[spec[1]].copy()
                elif spec[0] == "ratio":
                    cols[p] = np.clip(cols[spec[1]] * cols[p], spec[4], spec[5])
            out[sel] = np.stack([cols[p] for p in PARAM_NAMES], axis=1)
        return out, fam_idx

    @property
    def n_symmetry(self) -> int:
        """Number of symmetry classes a classifier of this preset has: 1 ... max(9, the largest m or M)."""
        return max(MAX_SYMMETRY, *(int(self.bounds(p)[1]) for p in ("m", "M")))

    def family_names(self) -> list[str]:
        return list(self.table["families"])


def get_preset(name: str) -> Preset:
    if name not in PRESET_TABLE:
        raise KeyError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return Preset(name)


# Handy templates (used as refinement starts and by the CSG scene generator).
TEMPLATES: dict[str, np.ndarray] = {
    "sphere": np.array([4, 2, 2, 2, 4, 2, 2, 2, 1, 1], dtype=np.float64),
    "box": np.array([4, 60, 60, 60, 4, 60, 60, 60, 1, 1], dtype=np.float64),
    "cylinder": np.array([4, 2, 2, 2, 4, 60, 60, 60, 1, 1], dtype=np.float64),
    "rounded_box": np.array([4, 8, 8, 8, 4, 8, 8, 8, 1, 1], dtype=np.float64),
}
