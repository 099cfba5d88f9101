"""The documents agree with the repository: fast checks, nothing is fitted.

- README.md's results block is what ``benchmarks/summarize.py`` prints from the current result files;
- CONTRIBUTING.md's module map lists exactly the modules on disk: every ``.py`` file under csgfit/, regpn/ and
  pipelines/ except the packages' ``__init__.py`` (private ``_name.py`` modules included), and every script
  ``benchmarks/*.py``; a map entry is a line ``- `path/to/module.py` — what it is``;
- README.md's first commands are ``make demo`` and ``make test``;
- no document holds an absolute path of a machine (``/work/``, ``/tmp/``, ``/home/``).
"""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MAPPED_PACKAGES = ("csgfit", "regpn", "pipelines")
MAP_ENTRY = re.compile(r"^- `([^`]+\.py)` — \S")
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:work|tmp|home)/")


def _summarize():
    spec = importlib.util.spec_from_file_location("summarize", REPO / "benchmarks" / "summarize.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _documents() -> list[Path]:
    docs = [REPO / name for name in ("README.md", "RESULTS.md", "CHANGELOG.md", "CONTRIBUTING.md")]
    return [p for p in docs if p.is_file()] + sorted((REPO / "docs").glob("**/*.md"))


def test_readme_results_block_is_the_summary():
    summarize = _summarize()
    block = summarize.readme_block((REPO / "README.md").read_text())
    assert block == "\n" + summarize.table(), "README's results table is stale: python benchmarks/summarize.py --write"


def test_summary_rows_link_existing_result_files():
    table = _summarize().table()
    links = re.findall(r"\]\((benchmarks/results/[^)]+)\)", table)
    assert links, "the results table links no result file"
    missing = sorted({link for link in links if not (REPO / link).is_file()})
    assert not missing, f"the results table links missing files: {missing}"


def test_contributing_module_map_matches_the_files():
    lines = (REPO / "CONTRIBUTING.md").read_text().splitlines()
    mapped = [m.group(1) for m in map(MAP_ENTRY.match, lines) if m]
    duplicates = sorted({p for p in mapped if mapped.count(p) > 1})
    assert not duplicates, f"listed twice in CONTRIBUTING.md's module map: {duplicates}"
    on_disk = {p.relative_to(REPO).as_posix() for package in MAPPED_PACKAGES for p in (REPO / package).rglob("*.py")
               if p.name != "__init__.py"}
    on_disk |= {p.relative_to(REPO).as_posix() for p in (REPO / "benchmarks").glob("*.py")}
    missing, stale = sorted(on_disk - set(mapped)), sorted(set(mapped) - on_disk)
    assert not missing and not stale, (f"CONTRIBUTING.md's module map: not listed {missing}; "
                                       f"listed but not on disk {stale}")


def test_readme_opens_with_make_demo_and_make_test():
    text = (REPO / "README.md").read_text()
    block = re.search(r"^```[a-z]*\n(.*?)^```", text, flags=re.S | re.M)
    assert block, "README.md shows no command block"
    commands = [line.split("#")[0].strip() for line in block.group(1).splitlines()]
    commands = [c for c in commands if c]
    assert commands[:2] == ["make demo", "make test"], f"README.md's first commands: {commands[:2]}"


@pytest.mark.parametrize("path", _documents(), ids=lambda p: p.relative_to(REPO).as_posix())
def test_no_machine_paths_in_documents(path):
    hits = [f"{n}: {line.strip()}" for n, line in enumerate(path.read_text().splitlines(), 1)
            if MACHINE_PATH.search(line)]
    assert not hits, f"absolute machine paths in {path.relative_to(REPO)}: {hits}"
