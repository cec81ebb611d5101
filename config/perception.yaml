# Perception (§VII): part localisation, stain segmentation, passes per triangle, C_p.
# Read by cleaning_cell.core.{localisation,stain_segmentation,triangle_passes} through the
# perception node (the node's ROS parameters override the few operational ones).
# Units: metres, RGB 0..255, degrees where a name ends in _deg.

localisation:
  work_volume_min: [-0.7, -0.7, -0.05]   # world box the part can be in (crop first)
  work_volume_max: [0.7, 0.7, 1.3]
  table_z: 0.0                 # table top height in world (cell.yaml world: top face z = 0)
  table_tolerance: 0.01        # points within this of the table plane are dropped
  table_max_tilt_deg: 10.0
  cluster_eps: 0.015           # DBSCAN radius: clusters apart from the part's are dropped
  voxel_size: 0.008            # FPFH + RANSAC resolution
  icp_voxel_size: 0.0025       # ICP scene resolution
  icp_max_points: 8000         # ICP scene points kept (evenly thinned)
  model_spacing: 0.0015        # mean spacing of the points sampled from the CAD mesh
  fpfh_radius: 0.05
  normal_radius: 0.016
  ransac_max_iterations: 20000
  ransac_confidence: 0.999
  global_attempts: 4           # RANSAC seeds tried until one fits
  spin_search_steps: 36        # spin hypotheses about a near-symmetry axis (parts with one)
  icp_max_distance: 0.008      # final correspondence distance (3 sigma of the noise at 1.3 m)
  icp_iterations: 40
  prior_max_translation: 0.02  # accuracy of a prior (holder forward kinematics x grasp)
  prior_max_rotation_deg: 5.0
  min_points: 200
  min_fitness: 0.6             # refuse below: fraction of scene points matching the model
  max_rmse: 0.004              # refuse above: inlier RMSE, m
  max_contradiction: 0.15      # refuse above: fraction of the model the camera sees through
  contradiction_tolerance: 0.012
  seed: 11

# The part sits rigidly in the gripper: every view's ICP pose in the holder's flange frame
# estimates the same grasp, and their mean is 5x closer on the demo (0.6 mm / 0.45 deg against
# 2-3.3 mm / 0.5-1.0 deg per view). Off by default: with the accurate pose the demo's first
# round cleans more (95.3 % against 89.5 %), but the job ends at 96.8 % (99.7 % without): the
# patches left (the rim band, the wall under the rim, the outer bottom by the gripper) fail the
# pass planner's tool-side and arm collision checks, which the biased pose happened to pass
# (README, "Grasp fusion").
grasp_fusion:
  enabled: true
  slip_distance: 0.01          # m; a view farther than this from the mean restarts it (the part
  slip_angle_deg: 3.0          #   moved in the gripper); deg, the same for the rotation

segmentation:
  n_clusters: 4                # N_c; passes 0 .. N_c - 1
  seed: 5
  attempts: 3
  min_separation: 10.0         # RGB distance under which two clusters are one colour
  min_gap_ratio: 2.5           # ... or centre gap under this many member spreads
  min_brightness: 40.0         # brightest part pixel RGB norm under this: refuse (black image)
  max_pixels: 60000
  shading_correction: true     # divide out the lighting (normals from the mesh) first
  keep_palette: true           # later views use the first view's levels (not a fresh k-means)

visibility:
  k_sigma: 3.0                 # depth agreement within k sigma(z) (sigma from cell.yaml)
  min_tolerance: 0.004
  pose_margin: 0.003
  max_view_angle_deg: 75.0
