"""Shared fixtures (trimesh-style generic helpers)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# The property tests draw the same examples on every run (derandomized, no example database): a run passes or
# fails by the code, not by the draw. HYPOTHESIS_PROFILE=explore draws new examples each run, for fuzzing by hand.
settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def vectors_dir() -> Path:
    d = SHARED / "vectors"
    if not d.is_dir():
        if os.environ.get("CI"):  # CI lays shared/ beside the clone: missing vectors there is a failure
            pytest.fail(f"reference vectors missing: {d}")
        pytest.skip("shared/vectors not present beside the repository")
    return d


@pytest.fixture(autouse=True)
def _torch_threads():
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    yield


@pytest.fixture(autouse=True)
def _budget_clock_frozen(monkeypatch):
    """A fit's time budget (csgfit.budget) reads one clock; frozen here, so no test's result depends on how fast
    the machine runs (a budget that does not run out changes nothing). tests/csgfit/test_budget.py gives the
    budget clocks of its own."""
    import csgfit.budget

    monkeypatch.setattr(csgfit.budget, "clock", lambda: 0.0)
    yield
