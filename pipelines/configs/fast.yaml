# csgfit pipeline "fast": a quick look in a few seconds (fewer points, one start, short refinement).
# Keys as in default.yaml (documented in pipelines/schema.py); omitted keys take the schema defaults.
name: fast
version: 2
description: Quick preview - 8k points, regressor start only, 15 refinement steps, coarse mesh.

preprocess:
  stage: open3d_voxel
  target_points: 8000       # fewer points: every later stage is faster
  normal_k: 20
  remove_outliers: false    # skip the outlier test (clean scans)

segmentation:
  stage: ransac_dbscan
  shapes: [cylinder, plane]   # no spheres
  min_points: 80
  max_shapes: 15
  hypotheses: 60            # fewer RANSAC hypotheses per round

fit:
  stage: regpn_refine
  weights: default
  n_points: 256             # smaller regressor input
  multi_start: [regressor]  # one start only
  refine_steps: 15

assemble:
  stage: greedy_labelled
  n_volume_samples: 5000
  max_primitives: 8

output:
  mesh_resolution: [64, 32]   # coarse meshes (still corner-aligned)
  check_against_scan: false
  poor_retries: 0             # no second tries: a quick look
  time_budget: 10
