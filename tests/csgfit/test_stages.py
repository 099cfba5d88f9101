"""Stage registry: every schema key reaches a stage and is read by it; settings have the schema's defaults."""
from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

import pipelines
from pipelines.schema import OUTPUT, STAGES as SCHEMA_STAGES, defaults

from csgfit import stages
from csgfit.api import fit_primitives
from csgfit.synthetic.scenes import make_scene, scan_scene

#: Two pipelines that together select every registered stage once.
_RUNS = {
    "default": {},
    "alternatives": {"preprocess.stage": "passthrough", "fit.stage": "templates_only",
                     "assemble.stage": "beam_labelled"},
}


def _recording(cls, seen: set):
    """A subclass of the frozen settings class ``cls`` that notes every field a stage reads (reads by
    ``dataclasses.replace``, which copies all fields, do not count)."""
    names = {f.name for f in dataclasses.fields(cls)}

    def __getattribute__(self, name):
        if name in names and not sys._getframe(1).f_code.co_filename.endswith("dataclasses.py"):
            seen.add(name)
        return object.__getattribute__(self, name)

    return type(f"Recording{cls.__name__}", (cls,), {"__getattribute__": __getattribute__})


@pytest.fixture(scope="module")
def scan():
    # cylinders and free clusters where they meet (two of them get fitted): every setting has work to do; with
    # the scan's normals (estimated ones put the crease points on the faces: no free cluster is left to fit)
    return np.c_[scan_scene(make_scene("pipe_tee", 0), 4000, seed=0)]


@pytest.mark.parametrize("run", list(_RUNS))
def test_every_schema_key_is_read_by_its_stage(run, scan, monkeypatch):
    cfg = pipelines.with_overrides(pipelines.load("default"), **_RUNS[run])
    seen: dict[str, set] = {}
    for section, keys in stages.STAGES.items():
        for key, stage in keys.items():
            def wrapped(params, _build=stage.settings, _where=(section, key)):
                obj = _build(params)
                if obj is None:
                    return None
                seen[_where] = set()
                return _recording(type(obj), seen[_where])(**{f.name: getattr(obj, f.name)
                                                              for f in dataclasses.fields(obj)})
            monkeypatch.setitem(keys, key, stages.Stage(stage.run, wrapped))
    seen_out: set = set()
    monkeypatch.setattr(stages, "OutputConfig", _recording(stages.OutputConfig, seen_out))
    fit_primitives(scan, pipeline=cfg, seed=0, threads=1)
    for section, sc in cfg.stages().items():
        unread = set(SCHEMA_STAGES[section][sc.stage]) - seen.get((section, sc.stage), set())
        assert not unread, f"{section}.{sc.stage}: schema keys no stage reads: {sorted(unread)}"
    assert set(OUTPUT) <= seen_out, sorted(set(OUTPUT) - seen_out)


def test_settings_defaults_are_the_schema_defaults():
    """A settings class's default for a pipeline key is the schema's (of the stage named here; the other
    stages of a section pass all their values), so a default exists in one place: the schema."""
    from csgfit.assemble import BuildConfig
    from csgfit.fit import FitConfig
    from csgfit.preprocess import PreprocessConfig
    from csgfit.segmentation import SegmentationConfig

    homes = {PreprocessConfig: ("preprocess", "open3d_voxel"), SegmentationConfig: ("segmentation", "ransac_dbscan"),
             FitConfig: ("fit", "regpn_refine"), BuildConfig: ("assemble", "beam_labelled")}
    for cls, (section, key) in homes.items():
        plain = cls()
        for name, value in defaults(section, key).items():
            assert getattr(plain, name) == value, (cls.__name__, name)
    for section, keys in SCHEMA_STAGES.items():
        for key in keys:
            obj = stages.STAGES[section][key].settings(stages._frozen(defaults(section, key)))
            have = set() if obj is None else {f.name for f in dataclasses.fields(obj)}
            assert set(keys[key]) <= have, (section, key, sorted(set(keys[key]) - have))
            for name, value in defaults(section, key).items():
                assert getattr(obj, name) == value, (section, key, name)
    assert dataclasses.asdict(stages.OutputConfig()) == defaults("output")


def test_unregistered_stage_is_a_config_error():
    from csgfit.exceptions import ConfigError

    cfg = pipelines.load("default")
    bad = dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, stage="nosuch"))
    with pytest.raises(ConfigError, match="nosuch"):
        stages.build_chain(bad)
