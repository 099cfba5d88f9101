"""Thin walls scanned on both faces keep their thickness: a curved 2 mm shell is the difference of its two
cylinders, not a slab of the outer one or the convex hull (benchmarks/thin_walls.py measures six such parts)."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit.csg import CSGTree
from csgfit.csg.primitives import Primitive


def _shell():
    """120 degrees of a tube wall, radii 40 / 38 mm, 60 mm long."""
    tube = CSGTree.difference(Primitive.cylinder((0, 0, 0), (0, 0, 1), 40.0, 60.0),
                              Primitive.cylinder((0, 0, 0), (0, 0, 1), 38.0, 62.0))
    return CSGTree.intersection(tube, Primitive.box((30, 0, 0), (30, 80, 60)))


@pytest.mark.slow
@pytest.mark.parametrize("setting", ["uniform", "full_noisy"])
def test_a_curved_shell_keeps_its_two_millimetre_wall(setting):
    from csgfit import fit_primitives
    from csgfit.geometry import sample_surface
    from csgfit.synthetic.scanner import scanner_preset, virtual_scan

    true = _shell().to_trimesh()
    if setting == "uniform":
        pts, nrm, _ = sample_surface(true, 20000, seed=1)
        cloud = np.hstack([pts, nrm])
    else:  # six noisy views, with the scanner's stray points
        cloud = virtual_scan(true, scanner_preset(setting, random_pose=False), seed=1).points
    fit = fit_primitives(cloud, seed=0, threads=1)
    assert not fit.metrics["fallback"] and fit.metrics["verdict"] == "good"
    radii = sorted(p.dimensions()["radius"] for p in fit.primitives if p.kind == "cylinder")
    assert len(radii) == 2 and radii[1] - radii[0] == pytest.approx(2.0, abs=0.2)
    assert fit.to_mesh().volume == pytest.approx(true.volume, rel=0.03)
