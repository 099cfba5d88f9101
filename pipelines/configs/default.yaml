# csgfit pipeline "default": balanced quality and speed for a typical single-part scan.
#
# Each staged section names its stage by csgfit registry key (`stage:`); the other keys are that
# stage's parameters, checked by pipelines/schema.py (unknown keys are errors). Omitted keys take
# the schema's defaults. `*_frac` distances are fractions of the cloud's bounding-box diagonal;
# "auto" lets the stage estimate the value from the data (e.g. 3 sigma of the noise).
name: default
version: 2
description: Voxel down-sampling, cylinder-first RANSAC + DBSCAN, regressor + refinement, greedy tree.

preprocess:
  stage: open3d_voxel
  target_points: 20000      # points kept after voxel down-sampling
  normal_k: 30              # neighbours for normal estimation (normals in the file are kept)
  remove_outliers: true     # statistical outlier removal first
  outlier_neighbors: 20     # neighbours of the outlier test
  outlier_std: 2.5          # drop points beyond mean + 2.5 std of the neighbour distance

segmentation:
  stage: ransac_dbscan
  shapes: [cylinder, plane, sphere, cone, torus]   # tried in this order: cylinders first keep faceted ones whole
  distance_frac: auto       # RANSAC inlier distance; auto = 3 sigma of the estimated noise
  min_points: 50            # fewest inliers of a detected shape (and at least 0.25 % of the points)
  max_shapes: 30            # most shapes extracted
  hypotheses: 200           # RANSAC hypotheses per shape kind and round
  normal_angle_deg: 20.0    # an inlier's normal must agree within this angle (grown with the normals' noise)
  cluster_eps_factor: 2.0   # DBSCAN radius splitting a shape's inliers into connected parts, in sample spacings
  min_arc_deg: 72.0         # a cylinder's normals must cover at least this arc ...
  min_arc_fill: 0.7         # ... and fill 70 % of it (else box edges pass as cylinders)
  snap_axes_deg: 6.0        # snap axes to the dominant directions within this angle

fit:
  stage: regpn_refine
  weights: default          # regressor checkpoint: "default" (shipped), a shipped name or a path to a .safetensors file
  n_points: 512             # points per cluster fed to the regressor (farthest-point resampling)
  multi_start: [regressor, rounded_box, box, cylinder]   # refinement starts; the best fit wins (the
                            # rounded box beside the regressor: benchmarks/results/cluster_starts.md)
  refine_steps: 60          # refinement iterations per start (0 = regressor output only)
  exponent_max: 100.0       # bound on every exponent n: unbounded n runs off
  body_weights: parts       # regressor of the part's free-form body (hex nuts, star knobs, gears): its m
  body_starts: [regressor, symmetry, rounded_box]   # the body regressor's top m values, the measured
                            # symmetry harmonic, the rounded box (benchmarks/results/supershape_parts.md)

assemble:
  stage: greedy_labelled
  epsilon_frac: auto        # labelled samples p +- eps n; auto = 3 sigma, capped at half the wall
  n_volume_samples: 20000   # uniform samples in the box labelled by a vote of nearby normals
  max_primitives: 24        # largest tree (a cap of 16 held back the larger InverseCSG models)
  size_penalty: 0.001       # objective cost per primitive (fewer primitives at equal fit)
  min_gain: 0.0             # a search step is progress only when it gains more than this (fraction of the
                            # surface samples' weight); 0: any gain
  plane_holes: true         # round gaps in a face (bolt holes, bores the scanner barely saw into) are holes
  join_bores: true          # bores that stop short of each other with nothing seen between them are one bore
  snap: true                # design intent: parallel / coaxial axes, equal radii, dimensions on the grid
  snap_angle_deg: 2.0       # axes within 2 degrees become exactly parallel / perpendicular
  snap_grid: auto           # rounding step (scan units); auto = largest 1 or 5 x 10^k <= noise sigma / 2
  snap_cost_frac: 0.5       # a snap may raise a primitive's RMS distance by at most 0.5 sigma

output:
  mesh_resolution: [128, 64]   # [n_theta, n_phi] per primitive; n_theta % 8 == 0, n_phi % 4 == 0
  check_against_scan: true     # report coverage and cd of the result against the scan
  coverage_frac: 0.01          # a scan point is covered within 1 % of the diagonal
  poor_retries: 3              # a poor or fallback fit is tried again with 3 other seeds; the one nearest the scan wins
  time_budget: 20              # seconds a fit may take; the best checked tree so far when they run out (0: no limit)
