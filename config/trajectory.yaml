# Trajectory generation (§VI): raster paths, contact segments, IK along paths, repositioning.
# The tool (tip_diameter, tilt_tolerance_deg) and the arms (velocity limits) come from cell.yaml;
# the tool speed from process.yaml. Units: metres, seconds, radians (names ending in _deg are degrees).
raster:
  overlap: 0.2                # line spacing = tip_diameter * (1 - overlap)
  waypoint_spacing: 0.01      # m between waypoints along a line
  direction: principal        # principal (first principal axis of the patches) | cross | fixed
  fixed_direction: [1.0, 0.0, 0.0]   # sweep direction in the part frame, for direction: fixed
  per_island: true            # pick the direction per island (face-connected component)
  slope_percentile: 25.0      # plane spacing scaled by this percentile of the slope factor
  min_spacing_factor: 0.5     # ... but never below this fraction of the line spacing
  refine_levels: 2            # filler planes (1/2, 1/4 spacing) where target centroids are missed
  max_clean_gap: 0.02         # m of area needing no more passes a contact may slide over
  link_max_factor: 3.0        # lines farther apart than this x line spacing are not linked
  island_gap: 0.012           # m; stained faces this close (same side) are one island: a blob
                              # seen with specks around it is rastered once, not per speck

segments:
  min_length: 0.02            # m; shorter contact segments are dropped (and reported)
  normal_window: 5            # waypoints averaged for the tool axis (smoothed normal)
  tilt_margin: 0.8            # tool axis kept within this x tilt tolerance of the face normal
  tool_side_depth: 0.005      # m; part surface allowed this far behind the tool face inside the
                              # tool's cylinder (curvature and tilt under the disc); deeper = the
                              # tool's side touches (checked also with the overlay's F / S shift)
  tool_side_margin: 0.001     # m added to the tool radius for that check

ik:
  position_tol: 2.0e-4        # m
  axis_tol_deg: 0.5           # achieved vs commanded tool axis
  roll_weight: 0.3            # weight of the roll about the tool axis (0..1)
  max_joint_step_deg: 20.0    # joint change between waypoints beyond this (plus jump_ratio x
                              # the tool-axis change) = a change of IK branch: a split
  jump_ratio: 3.0
  max_iterations: 40
  restarts: 8                 # seeded restarts when tracking is lost
  seed: 0

motion:
  clearance: 0.03             # m retreat between contact segments; also the drivers' approach and
                              # retract of a contact path (sim_driver, kuka_bridge read it here)
  approach_height: 0.25       # m above the first / last contact pose of a pass (clears the demo bowl rim)
  approach_speed: 0.05        # m/s straight in and out along the tool axis (planner and drivers)
  transit_speed: 0.20         # m/s TCP speed of free moves between segments
  transit_spacing: 0.02       # m between the poses of a repositioning move
  velocity_scale: 0.5         # moves use this x cell.yaml robots.cleaner.velocity_limits_deg_s

# The stages of planning a pass, in order (core/paths/pass_stages.py): raster (contact segments
# over the target), touch_up (raster what is left uncovered again), dabs (short strokes over
# single patches left), repositioning (approach, transits, retreat); none: the no-op.
pipeline: [raster, touch_up, dabs, repositioning]

coverage:
  min_coverage: 0.99          # a pass plan below this share of its target area is flagged
  touch_up_rounds: 2          # raster patches a pass left uncovered again: 1 across, 2 + along
  max_dabs: 20                # then at most this many short strokes over single patches left
