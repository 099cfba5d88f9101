"""A fit's time budget (csgfit.budget): clocks given by the tests, so every case is decided by the code, not by the
machine's speed; and the incremental scoring of the assembly search against a replay of every trial."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import csgfit.budget
from csgfit import fit_primitives
from csgfit.api import _segmentation_key
from csgfit.assemble.search import (_prune, _reorder, _search_component, apply_sequence, prefix_states, search,
                                    suffix_maps)
from csgfit.budget import Budget, fit_budget
from csgfit.exceptions import FitWarning, ParameterError


class Ticks:
    """A clock that advances ``step`` seconds every time it is read."""

    def __init__(self, step: float) -> None:
        self.t, self.step = 0.0, step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


# ------------------------------------------------------------------------------------------------
# the budget itself
# ------------------------------------------------------------------------------------------------
def test_budget_left_expired_fits_and_report():
    now = [0.0]
    b = Budget(20.0, lambda: now[0])
    assert b.limited and b.left() == pytest.approx(15.0)  # 20 s less the reserve (25 %, at most 5 s)
    assert not b.expired("search") and b.fits(10.0, "retries") and b.report() is None and b.message() is None
    now[0] = 12.0
    assert not b.fits(10.0, "retries") and b.cut == ["retries"]
    now[0] = 15.5
    assert b.expired("search") and b.expired("search") and b.cut == ["retries", "search"]
    assert b.report() == {"seconds": 20.0, "cut": ["retries", "search"]}
    assert "20 s" in b.message() and "\n" not in b.message()


@pytest.mark.parametrize("seconds", [None, 0, 0.0])
def test_no_limit_never_expires(seconds):
    b = Budget(seconds, Ticks(1e6))
    assert not b.limited and b.left() == float("inf") and not b.expired("x") and b.fits(1e12, "y")
    assert b.report() is None


def test_a_small_budget_keeps_a_reserve():
    assert Budget(1.0, lambda: 0.0).left() == pytest.approx(0.75)
    assert Budget(60.0, lambda: 0.0).left() == pytest.approx(55.0)


def test_fit_budget_is_the_current_one_inside_only():
    assert not csgfit.budget.current().limited
    with fit_budget(5.0) as b:
        assert csgfit.budget.current() is b
    assert not csgfit.budget.current().limited


# ------------------------------------------------------------------------------------------------
# the search: incremental scoring equals a replay; stop= ends it
# ------------------------------------------------------------------------------------------------
def _replay_prune(C, labels, weight, steps, penalty):
    """The pruning pass as a replay of every trial sequence (the reference for the incremental one)."""
    def obj(st):
        return float(np.sum(weight[apply_sequence(C, st) != labels])) + penalty * len(st)

    cur, changed = obj(steps), True
    while changed and len(steps) > 1:
        changed = False
        for i in reversed(range(len(steps))):
            trial = steps[:i] + steps[i + 1:]
            if trial and trial[0][0] == "union" and obj(trial) <= cur:
                steps, cur, changed = trial, obj(trial), True
                break
    return steps


def _replay_reorder(C, labels, weight, steps, penalty):
    def obj(st):
        return float(np.sum(weight[apply_sequence(C, st) != labels])) + penalty * len(st)

    cur, improved = obj(steps), True
    while improved:
        improved = False
        for i in range(len(steps)):
            rest = steps[:i] + steps[i + 1:]
            for j in range(len(rest) + 1):
                trial = rest[:j] + [steps[i]] + rest[j:]
                if j != i and trial[0][0] == "union" and obj(trial) < cur - 1e-9:
                    steps, cur, improved = trial, obj(trial), True
                    break
            if improved:
                break
    return steps


def _problem(seed: int, K: int = 9, S: int = 400):
    rng = np.random.default_rng(seed)
    C = rng.random((K, S)) < rng.uniform(0.1, 0.5, (K, 1))
    labels = rng.random(S) < 0.4
    weight = rng.uniform(0.5, 2.0, S)
    ops = ["union"] + list(rng.choice(["union", "difference", "intersection"], K - 1))
    steps = [(str(op), int(k)) for op, k in zip(ops, rng.permutation(K))]
    return C, labels, weight, steps


@pytest.mark.parametrize("seed", range(12))
def test_incremental_prune_and_reorder_equal_the_replay(seed):
    C, labels, weight, steps = _problem(seed)
    for penalty in (0.0, 1.0, 8.0):
        assert _prune(C, labels, weight, list(steps), penalty) == _replay_prune(C, labels, weight, list(steps), penalty)
        assert _reorder(C, labels, weight, list(steps), penalty) == \
            _replay_reorder(C, labels, weight, list(steps), penalty)


@pytest.mark.parametrize("seed", range(6))
def test_prefix_states_and_suffix_maps_compose_to_the_sequence(seed):
    C, _, _, steps = _problem(seed)
    full = apply_sequence(C, steps)
    prefix, suffix = prefix_states(C, steps), suffix_maps(C, steps)
    for j in range(len(steps) + 1):
        f0, f1 = suffix[j]
        assert np.array_equal(np.where(prefix[j], f1, f0), full)


def test_search_stop_returns_an_early_answer_and_never_stopping_changes_nothing():
    C, _, weight, _ = _problem(3, K=12, S=600)
    labels = (C[0] | C[1]) & ~C[2]  # one union already helps; the full answer needs three steps
    roles = np.array([1, 1, -1] + [1] * 9)
    plain = search(C, labels, weight, roles, penalty=1.0, beam=3)
    assert search(C, labels, weight, roles, penalty=1.0, beam=3, stop=lambda: False) == plain
    early = search(C, labels, weight, roles, penalty=1.0, beam=3, stop=lambda: True)
    assert 1 <= len(early.steps) <= len(plain.steps) and early.objective >= plain.objective - 1e-9
    assert len(plain.steps) >= 2
    steps, _ = _search_component(C, labels, weight, roles, 1.0, 3, 24, True, stop=lambda: True)
    assert len(steps) == 1  # one beam step, nothing inserted or moved after it


# ------------------------------------------------------------------------------------------------
# fit_primitives under a budget
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def box_cloud():
    from csgfit.csg.primitives import Primitive
    from csgfit.csg.tree import CSGTree
    from csgfit.geometry import sample_surface

    from csgfit.csg.evaluate import mesh_of

    tree = CSGTree.difference(Primitive.box([0, 0, 0], [40, 30, 20]),
                              Primitive.cylinder([0, 0, 0], [0, 0, 1], 6.0, 30.0))
    pts, nrm, _ = sample_surface(mesh_of(tree), 6000, seed=0)
    return np.c_[pts, nrm]


def test_a_budget_that_does_not_run_out_changes_nothing(box_cloud):
    none = fit_primitives(box_cloud, seed=0, threads=1, time_budget=0)
    large = fit_primitives(box_cloud, seed=0, threads=1, time_budget=3600)
    default = fit_primitives(box_cloud, seed=0, threads=1)
    assert "time_budget" not in default.metrics
    # the budget is part of the pipeline config that tree.json records; the tree and the metrics are the same
    docs = [json.loads(f.to_json()) for f in (none, large, default)]
    assert [d["pipeline"]["config"]["output"]["time_budget"] for d in docs] == [0.0, 3600.0, 20.0]
    for d in docs[1:]:
        assert d["tree"] == docs[0]["tree"] and d["metrics"] == docs[0]["metrics"]


def test_a_budget_that_runs_out_returns_a_checked_tree_and_says_so(box_cloud, monkeypatch):
    monkeypatch.setattr(csgfit.budget, "clock", Ticks(0.5))  # every reading of the clock: half a second later
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FitWarning)
        fit = fit_primitives(box_cloud, seed=0, threads=1, time_budget=2.0)
    assert fit.metrics["time_budget"]["seconds"] == 2.0
    assert fit.metrics["time_budget"]["cut"]
    assert fit.metrics["valid"] and fit.metrics["verdict"] in ("good", "partial", "poor", "fallback")
    said = [str(w.message) for w in caught if "time budget" in str(w.message)]
    assert len(said) == 1 and "\n" not in said[0]
    # the same ticking clock: the same cut, the same tree
    monkeypatch.setattr(csgfit.budget, "clock", Ticks(0.5))
    with pytest.warns(FitWarning, match="time budget"):
        again = fit_primitives(box_cloud, seed=0, threads=1, time_budget=2.0)
    assert again.to_json() == fit.to_json()


@pytest.fixture(scope="module")
def bracket_cloud():
    from csgfit.synthetic.scenes import make_scene, scan_scene

    pts, nrm = scan_scene(make_scene("l_bracket", 0), 3000, seed=0)
    return np.c_[pts, nrm]


@pytest.mark.slow
def test_no_retry_starts_when_the_budget_cannot_hold_one(bracket_cloud, monkeypatch):
    import csgfit.assemble.guard as guard

    monkeypatch.setattr(guard, "GOOD_COVERAGE", 1.01)  # every fit is "poor": the retry path
    monkeypatch.setattr(csgfit.budget, "clock", Ticks(1.0))  # the first try's own checks use the budget up
    with pytest.warns(FitWarning, match="time budget"):
        fit = fit_primitives(bracket_cloud, seed=0, threads=1, time_budget=20)
    assert "the retries with other seeds" in fit.metrics["time_budget"]["cut"]
    assert [t["seed"] for t in fit.metrics["attempts"]] == [0] and fit.metrics["attempts"][0]["kept"]


@pytest.mark.slow
def test_a_retry_that_segments_as_an_earlier_try_reuses_its_fitted_shapes(bracket_cloud, monkeypatch):
    import csgfit.api
    import csgfit.assemble.guard as guard

    monkeypatch.setattr(guard, "GOOD_COVERAGE", 1.01)
    import csgfit.stages

    monkeypatch.setattr(csgfit.api, "retry_seed", lambda seed, attempt: seed)  # every retry: the first try's draws
    calls = []
    fit_stage = csgfit.stages._fit
    monkeypatch.setattr(csgfit.stages, "_fit", lambda *a: calls.append(1) or fit_stage(*a))
    fit = fit_primitives(bracket_cloud, seed=0, threads=1)
    tries = fit.metrics["attempts"]
    assert [t["seed"] for t in tries] == [0] * 4 and [t.get("fits_of") for t in tries] == [None, 0, 0, 0]
    assert len(calls) == 1  # segmented four times, fitted once, assembled four times
    assert len({t["cd_seen"] for t in tries}) == 1  # the same seed: the same assembly each time
    once = fit_primitives(bracket_cloud, seed=0, threads=1, **{"output.poor_retries": 0})
    assert json.loads(once.to_json())["tree"] == json.loads(fit.to_json())["tree"]


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), True, "20"])
def test_bad_time_budget_is_a_parameter_error(box_cloud, bad):
    with pytest.raises(ParameterError, match="time_budget"):
        fit_primitives(box_cloud[:50], time_budget=bad)


def test_segmentation_key_tells_segmentations_apart():
    from types import SimpleNamespace as NS

    a = NS(segments=(NS(kind="plane", indices=np.arange(5)),), labels=np.array([0, 0, 0, 0, 0, -1]))
    b = NS(segments=(NS(kind="plane", indices=np.arange(5)),), labels=np.array([0, 0, 0, 0, 0, -1]))
    c = NS(segments=(NS(kind="cylinder", indices=np.arange(5)),), labels=np.array([0, 0, 0, 0, 0, -1]))
    d = NS(segments=(NS(kind="plane", indices=np.arange(4)),), labels=np.array([0, 0, 0, 0, -1, -1]))
    assert _segmentation_key(a) == _segmentation_key(b)
    assert len({_segmentation_key(x) for x in (a, c, d)}) == 3
