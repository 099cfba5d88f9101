"""Assembly stage: primitives -> CSG tree.

Candidate solids and cavities come from the segmented surfaces (:mod:`.surfaces`, :mod:`.candidates`,
:mod:`.cells`) and from the fitted free primitives; labelled inside/outside samples from the scan
(:mod:`.labels`) score them; a beam search over union / difference / intersection steps (:mod:`.search`) picks
the tree, which :mod:`.build` checks against the scan with manifold3d. The tree type itself lives in
:mod:`csgfit.csg`.
"""
from __future__ import annotations

from .build import BuildConfig, BuildResult, build_tree, chamfer_to_scan, hull_tree

__all__ = ["BuildConfig", "BuildResult", "build_tree", "chamfer_to_scan", "hull_tree"]
