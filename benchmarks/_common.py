"""Shared helpers for benchmark scripts: machine/commit info and result files.

One current result per benchmark: a run writes ``benchmarks/results/<name>.json`` (and the script's
``<name>.md`` beside it, named by :func:`result_path`), replacing the previous run; the history is the git log.
A script's default name is its benchmark's name. A run over a subset of the benchmark (fewer models, fewer
objects, ...) is marked with :func:`mark_partial` (or :func:`mark_partial_if_subset`) and writes
``<name>_partial.{json,md}`` instead, which git ignores, so it never replaces the current result.

Result files never carry absolute paths of the machine that wrote them: :func:`write_result` (and the
scripts' markdown / text reports, through :func:`relative_paths`) store paths relative to the repository
root (``out/benchmarks/...``; the data folder beside the repository as ``../shared/...``).
"""
from __future__ import annotations

import json
import os
import platform
import re
import shlex
import subprocess
import sys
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


_PARTIAL_REASONS: list[str] = []


def mark_partial(reason: str) -> None:
    """Mark this run as partial (``reason``, e.g. ``"--models 067,068"``): its results go to ``<name>_partial``."""
    _PARTIAL_REASONS.append(reason)


def mark_partial_if_subset(args, parser, *dests: str) -> list[str]:
    """Mark the run partial when one of the options ``dests`` (argparse ``dest`` names) selects a subset.

    A numeric option counts when it is smaller than its default (``--n 8`` of 50), any other when it differs
    from its default (``--models 067``, ``--variants clean``). Returns the reasons found (also recorded).
    """
    reasons = []
    for dest in dests:
        value, default = getattr(args, dest), parser.get_default(dest)
        numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
        if (numeric and isinstance(default, (int, float)) and value < default) or (not numeric and value != default):
            reasons.append(f"--{dest.replace('_', '-')} {value}")
    for reason in reasons:
        mark_partial(reason)
    return reasons


def is_partial() -> bool:
    return bool(_PARTIAL_REASONS)


def result_name(name: str) -> str:
    """The file stem a result called ``name`` is written under: ``name``, or ``name_partial`` for a partial run."""
    return f"{name}_partial" if is_partial() and not name.endswith("_partial") else name


def result_path(name: str, suffix: str = ".json") -> Path:
    """``benchmarks/results/<result_name(name)><suffix>``: where a script writes its ``.md`` (or other) file."""
    return RESULTS / f"{result_name(name)}{suffix}"


def machine_class() -> str:
    """The kind of machine, without naming it: ``"x86_64, 2 cores, Linux"``."""
    return f"{platform.machine() or 'unknown'}, {os.cpu_count()} cores, {platform.system() or 'unknown'}"


def command_line(argv: list[str] | None = None) -> str:
    """The command that ran this benchmark, as typed from the repository root: ``python benchmarks/x.py ...``."""
    argv = list(sys.argv if argv is None else argv)
    if not argv:
        return "python"
    script = relative_paths(str(Path(argv[0]).resolve())) if argv[0] else argv[0]
    return shlex.join(["python", script, *(relative_paths(a) for a in argv[1:])])


#: The commit a benchmark run started from (taken when this module is imported, so that the run's own outputs, a
#: picture or a result file written before the last one, do not mark it dirty).
RUN_COMMIT = commit_id()


def write_result(name: str, payload: dict, *, partial: bool | None = None) -> Path:
    """Write ``benchmarks/results/<name>.json`` (``<name>_partial.json`` for a partial run) and return its path.

    The file holds the benchmark's name, the date (UTC), the commit, the command line, the machine class and
    details, whether the run was partial (and why), then ``payload``; paths are stored relative to the
    repository. ``partial=True`` marks the run partial here (as :func:`mark_partial` does); by default the
    marks made so far decide.
    """
    if partial:
        mark_partial("write_result(partial=True)")
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = result_path(name)
    doc = relative_paths({"benchmark": name, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                          "commit": RUN_COMMIT, "command": command_line(), "machine_class": machine_class(),
                          "machine": machine_info(), "partial": is_partial(),
                          **({"partial_reasons": list(_PARTIAL_REASONS)} if is_partial() else {}), **payload})
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)
    return path
