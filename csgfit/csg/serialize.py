"""tree.json version 2: write and read a CSG tree with its provenance (version-1 files read as well).

Version 2 added the cone and torus leaf types (params ``taper`` / ``tube``) and two informational fields per
leaf: ``dims`` (named dimensions in scan units, :meth:`~csgfit.csg.primitives.Primitive.dimensions`) and
``description`` (:func:`csgfit.report.describe.describe`); a version-1 document is a valid version-2 document apart
from its version number.

Layout (schema in ``csgfit/schemas/tree.schema.json``)::

    {"format": "csgfit.tree", "version": 2,
     "input": {"file", "n_points", "bbox"}, "tree": <node>, "metrics": {...},
     "pipeline": {"name", "config"}, "seed", "csgfit_version"}

Determinism: keys are sorted, the layout is fixed, and floats are written in one of two ways:

* geometry (everything under ``tree``) with Python's shortest round-trip repr (at most 17
  significant digits), so a tree read back is bit-identical and re-meshes to the same mesh;
* everything else (input bbox, metrics, config) rounded to :data:`SIGNIFICANT_DIGITS`
  significant digits, so tiny float noise in a rerun does not change the bytes.

Rounding is idempotent, so writing a document that was read gives the same bytes.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._atomic import atomic_write_text
from ..exceptions import CsgfitError, InputFileError, TreeFormatError
from .tree import CSGTree

__all__ = ["TREE_FORMAT", "TREE_VERSION", "SIGNIFICANT_DIGITS", "InputSummary", "TreeDocument",
           "tree_document", "dumps_tree_json", "write_tree_json", "loads_tree_json", "read_tree_json",
           "validate_tree_document", "load_schema", "csgfit_version"]

TREE_FORMAT = "csgfit.tree"
TREE_VERSION = 2
#: Versions this csgfit reads.
READ_VERSIONS = (1, 2)
#: Significant digits of floats outside the tree (metrics, bbox, config).
SIGNIFICANT_DIGITS = 9
_MAX_MESSAGE = 240


@dataclass(frozen=True)
class InputSummary:
    """The scan a tree was fitted to: file name, point count, bounding box ((2, 3) or None)."""

    file: str | None = None
    n_points: int = 0
    bbox: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    @classmethod
    def from_points(cls, points, file: str | os.PathLike | None = None) -> "InputSummary":
        """Summary of an (N, 3) cloud; ``file`` is stored by its base name."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        bbox = None if len(p) == 0 else (tuple(p.min(0).tolist()), tuple(p.max(0).tolist()))
        return cls(None if file is None else os.path.basename(os.fspath(file)), int(len(p)), bbox)

    def to_dict(self) -> dict[str, Any]:
        bbox = None if self.bbox is None else [list(map(float, self.bbox[0])), list(map(float, self.bbox[1]))]
        return {"file": self.file, "n_points": int(self.n_points), "bbox": bbox}


@dataclass(frozen=True)
class TreeDocument:
    """A tree.json's content. ``metrics`` and ``pipeline_config`` are plain JSON dicts."""

    tree: CSGTree
    input: InputSummary = field(default_factory=InputSummary)
    metrics: Mapping[str, Any] = field(default_factory=dict)
    pipeline_name: str = "none"
    pipeline_config: Mapping[str, Any] = field(default_factory=dict)
    seed: int | None = None
    csgfit_version: str = ""


def tree_document(tree: "CSGTree | TreeDocument", *, input: Any = None, metrics: Mapping | None = None,
                  pipeline: Any = None, seed: int | None = None) -> dict[str, Any]:
    """The tree.json content as a plain dict, floats already normalised (see the module docstring).

    Parameters
    ----------
    tree : CSGTree or TreeDocument
        A document supplies every other field (keyword arguments are then ignored).
    input : InputSummary, Mapping {file, n_points, bbox} or None
    metrics : Mapping, optional
        Global metrics by name (``cd``, ``coverage``, ``n_prims``, ...: :func:`csgfit.fit_primitives`);
        non-finite numbers are written as null.
    pipeline : Mapping {name, config}, an object with ``name`` and ``to_dict()`` (a
        ``pipelines.PipelineConfig``), or None (name "none", empty config)
    seed : int, optional
    """
    if isinstance(tree, TreeDocument):
        doc = tree
        tree, input, metrics, seed = doc.tree, doc.input, doc.metrics, doc.seed
        pipeline = {"name": doc.pipeline_name, "config": doc.pipeline_config}
        version = doc.csgfit_version or csgfit_version()
    else:
        version = csgfit_version()
    if not isinstance(tree, CSGTree):
        raise TreeFormatError(f"cannot write tree.json: expected a CSGTree, got {type(tree).__name__}")
    return {
        "format": TREE_FORMAT,
        "version": TREE_VERSION,
        "input": _rounded(_input_dict(input)),
        "tree": _plain(tree.to_dict()),
        "metrics": _rounded(dict(metrics or {})),
        "pipeline": _rounded(_pipeline_dict(pipeline)),
        "seed": None if seed is None else int(seed),
        "csgfit_version": version,
    }


def dumps_tree_json(tree: "CSGTree | TreeDocument", **kwargs: Any) -> str:
    """tree.json text (validated against the schema). Keywords as in :func:`tree_document`."""
    doc = tree_document(tree, **kwargs)
    validate_tree_document(doc, source="tree.json being written")
    return _dump(doc, 0) + "\n"


def write_tree_json(path: str | os.PathLike, tree: "CSGTree | TreeDocument", **kwargs: Any) -> Path:
    """Validate and atomically write a tree.json; returns the path. Keywords as in :func:`tree_document`."""
    return atomic_write_text(path, dumps_tree_json(tree, **kwargs))


def read_tree_json(path: str | os.PathLike) -> TreeDocument:
    """Read and validate a tree.json.

    Raises
    ------
    InputFileError
        If the file is missing or unreadable.
    TreeFormatError
        If the content is not a valid tree.json of a version in :data:`READ_VERSIONS` (one-line message).
    """
    shown = os.fspath(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputFileError(f"tree file {shown!r} does not exist") from None
    except IsADirectoryError:
        raise InputFileError(f"tree file {shown!r} is a directory") from None
    except OSError as exc:
        raise InputFileError(f"cannot read tree file {shown!r}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TreeFormatError(f"{shown}: not UTF-8 text (byte {exc.start})") from None
    return loads_tree_json(text, source=shown)


def loads_tree_json(text: str, *, source: str = "<string>") -> TreeDocument:
    """Parse tree.json text (see :func:`read_tree_json`)."""
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise TreeFormatError(f"{source}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except ValueError as exc:
        raise TreeFormatError(f"{source}: {exc}") from None
    validate_tree_document(doc, source=source)
    try:
        tree = CSGTree.from_dict(doc["tree"])
    except (CsgfitError, KeyError, TypeError, ValueError) as exc:
        raise TreeFormatError(_clip(f"{source}: invalid tree: {exc}")) from None
    inp = doc["input"]
    bbox = None if inp["bbox"] is None else (tuple(inp["bbox"][0]), tuple(inp["bbox"][1]))
    return TreeDocument(tree=tree, input=InputSummary(inp["file"], int(inp["n_points"]), bbox),
                        metrics=doc["metrics"], pipeline_name=doc["pipeline"]["name"],
                        pipeline_config=doc["pipeline"]["config"], seed=doc["seed"],
                        csgfit_version=doc["csgfit_version"])


def validate_tree_document(doc: Any, *, source: str = "tree.json") -> None:
    """Raise :class:`TreeFormatError` unless ``doc`` (parsed JSON) is a valid document of a readable version."""
    if not isinstance(doc, dict):
        raise TreeFormatError(f"{source}: top level must be a JSON object, got {type(doc).__name__}")
    if doc.get("format") != TREE_FORMAT:
        raise TreeFormatError(f"{source}: not a csgfit tree file (format is {doc.get('format')!r}, "
                              f"expected {TREE_FORMAT!r})")
    if doc.get("version") not in READ_VERSIONS or isinstance(doc.get("version"), bool):
        raise TreeFormatError(f"{source}: unsupported tree.json version {doc.get('version')!r} "
                              f"(this csgfit reads versions {', '.join(map(str, READ_VERSIONS))})")
    import jsonschema

    error = jsonschema.exceptions.best_match(_validator().iter_errors(doc))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top level)"
        raise TreeFormatError(_clip(f"{source}: {where}: {error.message}"))


@lru_cache(maxsize=1)
def load_schema() -> dict[str, Any]:
    """The tree.json JSON Schema (draft 2020-12) shipped in ``csgfit/schemas``."""
    from importlib.resources import files

    return json.loads(files("csgfit").joinpath("schemas", "tree.schema.json").read_text(encoding="utf-8"))


@lru_cache(maxsize=1)
def csgfit_version() -> str:
    """The installed csgfit version ("0+unknown" when not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("csgfit")
    except PackageNotFoundError:
        return "0+unknown"


# ---------------------------------------------------------------------------------------------
# helpers


@lru_cache(maxsize=1)
def _validator():
    import jsonschema

    # the shipped schema's own validity against the draft's meta-schema is a test (tests/csgfit/test_csg_tree.py),
    # not a cost of every process that writes a tree
    return jsonschema.Draft202012Validator(load_schema())


def _input_dict(inp: Any) -> dict[str, Any]:
    if inp is None:
        return InputSummary().to_dict()
    if isinstance(inp, InputSummary):
        return inp.to_dict()
    if isinstance(inp, Mapping):
        return {"file": inp.get("file"), "n_points": inp.get("n_points", 0), "bbox": inp.get("bbox")}
    raise TreeFormatError(f"cannot write tree.json: input must be an InputSummary or a mapping, "
                          f"got {type(inp).__name__}")


def _pipeline_dict(pipeline: Any) -> dict[str, Any]:
    if pipeline is None:
        return {"name": "none", "config": {}}
    if isinstance(pipeline, Mapping):
        return {"name": str(pipeline.get("name", "none")), "config": dict(pipeline.get("config") or {})}
    if hasattr(pipeline, "name") and hasattr(pipeline, "to_dict"):
        return {"name": str(pipeline.name), "config": pipeline.to_dict()}
    raise TreeFormatError(f"cannot write tree.json: pipeline must be a mapping {{name, config}} or a "
                          f"PipelineConfig, got {type(pipeline).__name__}")


def _plain(obj: Any, digits: int | None = None) -> Any:
    """numpy -> Python, tuples -> lists, floats rounded to ``digits`` significant digits (None: exact)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_plain(v, digits) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if not math.isfinite(x):
            return None
        if digits is None:
            return x  # geometry: exact, sign of zero included
        x = float(f"{x:.{digits}g}")
        return 0.0 if x == 0.0 else x  # -0.0 -> 0.0 so reruns do not differ by a sign
    if obj is None or isinstance(obj, str):
        return obj
    raise TreeFormatError(f"cannot write tree.json: value of type {type(obj).__name__} is not JSON data")


def _rounded(obj: Any) -> Any:
    return _plain(obj, SIGNIFICANT_DIGITS)


def _dump(obj: Any, level: int) -> str:
    """Deterministic JSON: sorted keys, two-space indent, arrays of scalars on one line."""
    pad, inner = "  " * level, "  " * (level + 1)
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dump(obj[k], level + 1)}" for k in sorted(obj)]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list):
        if all(not isinstance(v, (dict, list)) for v in obj):
            return "[" + ", ".join(_dump(v, level + 1) for v in obj) + "]"
        return "[\n" + ",\n".join(inner + _dump(v, level + 1) for v in obj) + "\n" + pad + "]"
    if isinstance(obj, float):
        return repr(obj)
    return json.dumps(obj)


def _reject_constant(name: str):
    raise ValueError(f"non-standard JSON number {name}")


def _clip(message: str) -> str:
    message = " ".join(message.split())
    return message if len(message) <= _MAX_MESSAGE else message[: _MAX_MESSAGE - 3] + "..."
