"""Pipeline configs: built-ins, validation messages, immutability, overrides, independence from csgfit."""
from __future__ import annotations

import ast
import dataclasses
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

import pipelines
from pipelines import PipelineConfig, PipelineError, available, from_dict, load, with_overrides
from pipelines.schema import OUTPUT, SECTIONS, STAGES

PKG = Path(pipelines.__file__).resolve().parent


def test_builtins_load_and_round_trip():
    assert available() == ["default", "fast", "industrial"]
    for name in available():
        cfg = load(name)
        assert isinstance(cfg, PipelineConfig) and cfg.name == name and cfg.source == f"builtin:{name}"
        assert cfg.version == 2 and cfg.description
        assert list(cfg.stages()) == list(SECTIONS[:-1])
        for section, stage in cfg.stages().items():
            assert stage.stage in STAGES[section]
            assert set(stage.params) == set(STAGES[section][stage.stage])  # defaults filled in
        assert set(cfg.output) == set(OUTPUT)
        assert from_dict(cfg.to_dict(), source=cfg.source) == cfg
        assert pickle.loads(pickle.dumps(cfg)) == cfg and hash(cfg) == hash(load(name))
    assert load(load("fast")) == load("fast")


def test_builtin_values():
    d, f, i = load("default"), load("fast"), load("industrial")
    assert d.fit.stage == "regpn_refine" and d.fit["refine_steps"] == 60
    assert d.fit["multi_start"] == ("regressor", "rounded_box", "box", "cylinder")
    assert d.segmentation["shapes"][0] == "cylinder"  # cylinders before planes (CSG_NOTES lesson 3)
    assert d.segmentation["distance_frac"] == "auto"
    assert f.preprocess["target_points"] < d.preprocess["target_points"] < i.preprocess["target_points"]
    assert f.output["mesh_resolution"] == (64, 32) and d.output["mesh_resolution"] == (128, 64)
    assert i.assemble.stage == "beam_labelled" and i.assemble["beam_width"] == 6
    assert d.to_dict()["fit"]["multi_start"] == ["regressor", "rounded_box", "box", "cylinder"]  # JSON-able lists


def test_default_yaml_documents_every_key():
    """default.yaml is the reference: every key of its stages appears, each with a comment."""
    import yaml

    text = (PKG / "configs" / "default.yaml").read_text()
    raw = yaml.safe_load(text)
    cfg = load("default")
    for section, stage in cfg.stages().items():
        assert set(raw[section]) == {"stage", *stage.params}
    assert set(raw["output"]) == set(OUTPUT)
    lines = [ln for ln in text.splitlines() if ln.startswith("  ") and ":" in ln and "stage:" not in ln]
    assert lines and all("#" in ln for ln in lines)


def test_frozen():
    cfg = load("default")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "x"
    with pytest.raises(TypeError):
        cfg.fit.params["refine_steps"] = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.fit.stage = "templates_only"


def test_overrides():
    cfg = load("default")
    new = with_overrides(cfg, **{"fit.refine_steps": 10}, preprocess__target_points=5000)
    assert new.fit["refine_steps"] == 10 and new.preprocess["target_points"] == 5000
    assert cfg.fit["refine_steps"] == 60  # the original is untouched
    assert with_overrides(cfg, {"description": "x"}).description == "x"
    beam = with_overrides(cfg, **{"assemble.beam_width": 3, "assemble.stage": "beam_labelled"})
    assert beam.assemble.stage == "beam_labelled" and beam.assemble["beam_width"] == 3
    assert with_overrides(cfg, **{"fit.exponent_max": 60}).fit["exponent_max"] == 60.0  # int -> float
    assert with_overrides(cfg) == cfg


@pytest.mark.parametrize("override, words", [
    ({"fit.refine_stepz": 1}, ["'fit.refine_stepz'", "did you mean 'refine_steps'"]),
    ({"fit.refine_steps": -1}, ["fit.refine_steps", "[0, 10000]", "-1"]),
    ({"fit.refine_steps": 2.5}, ["fit.refine_steps", "integer"]),
    ({"fit.refine_steps": True}, ["fit.refine_steps", "integer"]),
    ({"fit.stage": "magic"}, ["fit stage 'magic'", "regpn_refine"]),
    ({"fit.multi_start": ["regressor", "cone"]}, ["fit.multi_start[1]", "'cone'"]),
    ({"fit.multi_start": []}, ["fit.multi_start", "1 to 5 items"]),
    ({"output.mesh_resolution": [100, 64]}, ["mesh_resolution", "% 8"]),
    ({"output.mesh_resolution": [128]}, ["mesh_resolution", "2 items"]),
    ({"preprocess.remove_outliers": "yes"}, ["preprocess.remove_outliers", "true or false"]),
    ({"segmentation.distance_frac": "guess"}, ["segmentation.distance_frac", "'auto'"]),
    ({"segmentation.min_arc_fill": 1.5}, ["segmentation.min_arc_fill", "[0, 1]"]),
    ({"nosuch.key": 1}, ["'nosuch.key'"]),
    ({"colour": "red"}, ["'colour'"]),
    ({"version": 3}, ["version"]),
])
def test_invalid_values_name_the_key(override, words):
    with pytest.raises(PipelineError) as info:
        with_overrides(load("default"), **override)
    msg = str(info.value)
    assert "\n" not in msg and isinstance(info.value, ValueError)
    for w in words:
        assert w in msg, (w, msg)


def test_load_errors(tmp_path):
    with pytest.raises(PipelineError, match=r"unknown pipeline 'defualt' \(did you mean 'default'\?\)"):
        load("defualt")
    with pytest.raises(PipelineError, match="does not exist"):
        load(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("fit:\n  stage: [regpn\n")
    with pytest.raises(PipelineError, match="not valid YAML at line"):
        load(bad)
    bad.write_text("- a\n- b\n")
    with pytest.raises(PipelineError, match="must be a mapping"):
        load(bad)
    bad.write_text("fit: 3\n")
    with pytest.raises(PipelineError, match="section 'fit' must be a mapping"):
        load(bad)
    with pytest.raises(PipelineError):
        load(42)


def test_user_file_fills_defaults(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("description: mine\nfit:\n  stage: templates_only\n  refine_steps: 5\npreprocess:\n")
    cfg = load(path)
    assert cfg.name == "mine" and cfg.source == str(path)
    assert cfg.fit.stage == "templates_only" and cfg.fit["refine_steps"] == 5
    assert cfg.fit["multi_start"] == ("box", "cylinder", "sphere")
    assert cfg.preprocess == load("default").preprocess
    assert load(str(path)) == cfg


def test_version_1_files_load_with_the_removed_keys_dropped(tmp_path):
    path = tmp_path / "old.yaml"
    path.write_text("version: 1\nsegmentation:\n  iterations: 300\n  cluster_eps_frac: 0.02\n"
                    "fit:\n  refine_method: adam\n  fix_cylinder_spin: true\n  refine_steps: 7\n"
                    "assemble:\n  min_gain: 0.0001\n")
    with pytest.warns(UserWarning) as caught:
        cfg = load(path)
    msg = str(caught[0].message)
    assert "\n" not in msg and "version 1" in msg
    for key in ("segmentation.cluster_eps_frac", "fit.refine_method", "fit.fix_cylinder_spin", "assemble.min_gain"):
        assert key in msg
    assert cfg.version == 2 and cfg.segmentation["hypotheses"] == 60  # max(32, 300 // 5): what version 1 ran
    assert cfg.fit["refine_steps"] == 7 and cfg.assemble["min_gain"] == 0.0
    with pytest.raises(PipelineError, match="refine_method"):  # a version-2 file may not use them
        from_dict({"version": 2, "fit": {"refine_method": "adam"}})


def test_defaults_are_the_schema_defaults():
    from pipelines.schema import defaults

    for section, stages in STAGES.items():
        for stage, spec in stages.items():
            d = defaults(section, stage)
            assert set(d) == set(spec)
            assert from_dict({section: {"stage": stage}}).stages()[section].params.to_dict() == \
                {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
    assert set(defaults("output")) == set(OUTPUT)


def test_imports_nothing_of_ours():
    for py in PKG.rglob("*.py"):
        tree = ast.parse(py.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            assert not any(n.split(".")[0] in ("csgfit", "regpn") for n in names), (py, names)
    code = "import sys, pipelines; pipelines.load('default'); print(sorted(m for m in sys.modules " \
           "if m.split('.')[0] in ('csgfit', 'regpn')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
