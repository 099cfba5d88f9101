# csgfit pipeline "industrial": machined parts (plates, flanges, brackets, pipes) from real scanners:
# noisy, with outliers and faceted cylinders; spends more time on segmentation and tree search.
# Keys as in default.yaml (documented in pipelines/schema.py); omitted keys take the schema defaults.
name: industrial
version: 2
description: Real scans of machined parts - outlier removal, strict cylinder checks, beam-search tree.

preprocess:
  stage: open3d_voxel
  target_points: 30000
  normal_k: 40              # smoother normals on noisy scans
  remove_outliers: true
  outlier_neighbors: 30
  outlier_std: 2.0          # stricter outlier removal

segmentation:
  stage: ransac_dbscan
  shapes: [cylinder, plane, sphere, cone, torus]   # countersinks and chamfers as cones, fillets and grooves as tori
  distance_frac: auto
  min_points: 150
  max_shapes: 60            # parts with many holes
  hypotheses: 400
  normal_angle_deg: 25.0    # tolerate noisy normals
  min_arc_deg: 90.0         # faceted CAD cylinders: demand a wider gap-free arc
  min_arc_fill: 0.75
  snap_axes_deg: 6.0

fit:
  stage: regpn_refine
  weights: default
  n_points: 512
  multi_start: [regressor, box, cylinder, rounded_box]
  refine_steps: 120
  exponent_max: 100.0

assemble:
  stage: beam_labelled      # beam search with reordering instead of a greedy list (brittle on nested features)
  epsilon_frac: auto
  n_volume_samples: 40000
  max_primitives: 32
  size_penalty: 0.0005
  beam_width: 6
  split_components: true    # search each part of the primitive-overlap graph alone

output:
  mesh_resolution: [192, 96]
  check_against_scan: true
  coverage_frac: 0.01
  poor_retries: 3
  time_budget: 60
