"""Parts whose body is one free-form supershape (csgfit.synthetic.freeform_parts) as csgfit.synthetic.scenes kinds."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit.csg.evaluate import is_solid
from csgfit.report.describe import describe, section_kind
from csgfit.synthetic.freeform_parts import FREEFORM_KINDS, FREEFORM_PRIMITIVES, body_symmetry
from regpn.polygon import polygon_params
from csgfit.synthetic.scenes import SCENE_KINDS, make_scene, random_scene

WORDS = {"polygon_prism": "prism", "star_knob": "star prism", "gear_disc": "gear-like prism",
         "rounded_plate": "rounded rectangular prism", "superellipsoid_block": "block with rounded edges",
         "dome": "round block with rounded edges"}


@pytest.mark.parametrize("kind", FREEFORM_KINDS)
def test_each_kind_is_a_valid_posed_part_with_a_named_body(kind):
    scene = make_scene(kind, 3, random_pose=True, n_theta=64, n_phi=32)
    lo, hi = FREEFORM_PRIMITIVES[kind]
    assert lo <= scene.tree.n_primitives <= hi and is_solid(scene.mesh)
    body = next(p for p in scene.tree.primitives() if p.name == "body")
    assert body.kind == "supershape" and WORDS[kind] in describe(body)
    assert make_scene(kind, 3, random_pose=True, n_theta=64, n_phi=32).tree == scene.tree  # seeded


@pytest.mark.parametrize("m", range(3, 13))
def test_polygon_params_make_regular_polygons(m):
    """Flats at radius 1 and corners at the regular m-gon's 1 / cos(pi / m) (measured 0.35-0.66 % short for m >= 4;
    the triangle's corners stay rounded, 3.9 % short), exponents within the refinement's bound of 100."""
    params = polygon_params(m)
    kind, count, r_min, r_max = section_kind(params)
    assert kind == ("rounded polygon" if m == 3 else "polygon") and count == m and params[1:4].max() <= 100.0
    assert r_min == pytest.approx(1.0, abs=1e-6)
    assert r_max == pytest.approx(1 / np.cos(np.pi / m), rel=0.045 if m == 3 else 0.008)


def test_symmetries_cover_3_to_12_and_old_kinds_keep_their_streams():
    ms = {body_symmetry(make_scene("polygon_prism", s, n_theta=32, n_phi=16).tree) for s in range(40)}
    assert ms == set(range(3, 13))
    assert all(random_scene(s).kind in SCENE_KINDS for s in range(20))  # random scenes draw the old kinds only
