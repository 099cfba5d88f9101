"""Preprocessing stage: scan -> down-sampled, outlier-free cloud with unit outward normals and a noise estimate.

:func:`preprocess` (voxel down-sampling to a target count, statistical outlier removal, normals estimated and
oriented when the scan has none) returns :class:`Preprocessed`, which every later stage reads.
"""
from __future__ import annotations

from .cloud import PreprocessConfig, Preprocessed, preprocess

__all__ = ["PreprocessConfig", "Preprocessed", "preprocess"]
