"""Shared helpers for benchmark scripts: machine/commit info and result files.

Result files never carry absolute paths of the machine that wrote them: :func:`write_result` (and the
scripts' markdown / text reports, through :func:`relative_paths`) store paths relative to the repository
root (``out/benchmarks/...``; the data folder beside the repository as ``../shared/...``).
"""
from __future__ import annotations

import json
import os
import platform
import re
import subprocess
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"


def machine_info() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()}
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:  # pragma: no cover
        pass
    # the libraries whose versions move numbers (a new virtual environment changed normal orientation on some scans)
    from importlib.metadata import PackageNotFoundError, version

    libs = {}
    for dist in ("numpy", "scipy", "open3d-cpu", "open3d", "trimesh", "manifold3d", "networkx", "scikit-learn"):
        try:
            libs[dist] = version(dist)
        except PackageNotFoundError:
            pass
    info["libraries"] = libs
    return info


def commit_id(root: Path = REPO) -> str:
    """The checkout's HEAD commit, ``+dirty`` when tracked files differ from it (``root``: default this one)."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except OSError:  # pragma: no cover
        return "unknown"


def relative_paths(value):
    """``value`` (str, or dicts / lists / tuples of them) with absolute paths rewritten relative to the repo.

    A path inside the repository becomes relative to its root (``out/benchmarks/external/067/clean.ply``),
    one in the folder that holds the repository becomes ``../<folder>/...`` (``../shared/benchmarks/...``),
    one in the temporary folder ``<tmp>/...``; paths inside longer strings (error messages, profiler text)
    are rewritten too; a ``Path`` becomes a str. Other values are returned unchanged.
    """
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    if isinstance(value, str):
        for pattern, replacement in _PATH_PREFIXES:
            value = pattern.sub(lambda m: replacement if m.group(1) else (replacement.rstrip("/") or "."), value)
        return value
    if isinstance(value, dict):
        return {k: relative_paths(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [relative_paths(v) for v in value]
    return value


def _path_prefixes() -> list[tuple[re.Pattern, str]]:
    """(pattern of an absolute folder, then its separator or the name's end; replacement), longest first."""
    pairs = [(str(REPO), "")]
    if REPO.parent != Path(REPO.anchor):  # a repository at the file system's top keeps its parent as is
        pairs.append((str(REPO.parent), "../"))
    tmp = Path(tempfile.gettempdir()).resolve()
    if tmp != Path(tmp.anchor):
        pairs.append((str(tmp), "<tmp>/"))
    pairs.sort(key=lambda pair: -len(pair[0]))
    return [(re.compile(r"(?<![\w./-])" + re.escape(folder) + r"(?:(" + re.escape(os.sep) + r")|(?![\w.-]))"),
             replacement) for folder, replacement in pairs]


_PATH_PREFIXES = _path_prefixes()


def write_result(name: str, payload: dict) -> Path:
    """Write ``benchmarks/results/<name>.json``: name, date, commit, machine and ``payload``, paths relative."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    doc = relative_paths({"benchmark": name, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                          "commit": commit_id(), "machine": machine_info(), **payload})
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)
    return path
