# The simulator's own constants. Read ONLY by cleaning_cell/sim and the sim_driver node: the
# planner, perception and parameter learning never read this file. The abrasion constants below
# are what a real cell would not tell you; the other nodes learn them from experiments.
# Units: metres, radians (*_deg are degrees), seconds, newtons, pascals.

physics:
  dt: 0.004166666666666667         # s, one control/physics step (240 Hz)
  drive: motors                    # motors: PyBullet joint motors + stepSimulation (gravity
                                   #   compensated, as on the iiwa); kinematic: resetJointState
  motor_position_gain: 1.0         # PyBullet POSITION_CONTROL gain (1 = track in one step)
  realtime: false                  # true: pace motions to the wall clock
  collision_check_every: 8         # steps between collision checks (30 Hz at dt = 1/240)

arms:
  # joint speed limits: robots.<arm>.velocity_limits_deg_s of cell.yaml (one source of truth)
  velocity_tolerance: 1.02         # a trajectory may exceed a limit by this factor (rounding)
  start_tolerance: 0.02            # rad; a trajectory whose first point is at t = 0 must start here
  ik_position_tol: 5.0e-4          # m
  ik_orientation_tol_deg: 0.5
  ik_max_iterations: 200
  ik_damping: 1.0e-4               # damped least squares lambda^2
  leave_distance: 0.05             # m; a motion that starts in collision may go on while its
                                   #   contacts clear within this much flange travel ...
  leave_deepen_tolerance: 0.001    # m; ... none getting deeper than at its start by more
  # the arms start at robots.<arm>.home of cell.yaml (override here with start.<arm>)

table:
  color: [0.45, 0.45, 0.48, 1.0]

tool:
  color: [0.25, 0.35, 0.75, 1.0]
  face_band: 0.006                 # m; tool-part contact closer than this to the face is allowed

part:
  damage_force_limit: 40.0         # N; a commanded or measured normal force above it is refused
  clean_color: [226, 220, 204]     # RGB 0..255 of the bare part
  layer_darkening: [0.60, 0.52, 0.46]   # per-channel factor per paint layer (colour * f^layers)
  layer_thickness: 2.0e-5          # m of paint per layer (stain passes * this = thickness)
  collision_triangles: 1500        # the part decimated to this for arm-part collision checks

contact:
  surface_tolerance: 0.005         # m; a path pose farther than this from the part is off the part
  max_tilt_deg: 25.0               # tool axis within this of the surface normal (either side)
  max_speed: 0.5                   # m/s along the path
  # the approach and retract along the tool axis: trajectory.yaml motion.clearance (m) at
  # motion.approach_speed (m/s), the lead-in/out the planner plans with (one source)
  free_speed_scale: 0.5            # joint moves the driver plans itself run at this x limits
  start_tolerance: 0.002           # m; closer than this to the first pose: no approach move
  ik: path                         # path: the cell's path IK (core/paths/joint_path.py, trajectory.yaml
                                   #   ik + cell.yaml margin) resolves the redundancy as planned;
                                   #   pose: damped least squares pose by pose, roll free

impedance:                          # the controller model (Sunrise-like Cartesian impedance)
  max_deviation: 0.01              # m; commanded penetration and oscillation amplitude cap
  max_force: 150.0                 # N; force the controller can ever exert
  effective_mass: 2.6              # kg; arm + tool apparent mass for the oscillation response

abrasion:                           # SECRET: Preston's law with an efficiency that falls with speed
  # What parameter learning (§VIII) must find out (cleaning_cell/sim/abrasion.py docstring).
  # Calibrated so that the default process.yaml parameters remove 1.3x what they removed before
  # these effects existed (preston_k 3.2e-8, critical_speed 0.15 and none of the factors below),
  # and the noise is at most 2 sigma: the main job cleans at least as well per pass as before.
  # A stroke's C_p on test_coupon then peaks inside the bounds in speed, normal force and
  # frequency (and in stiffness at the resonance ridge), and force / speed too high burns.
  preston_k: 6.11258249130636e-08  # m^2/N: dh/dt = -k * p_eff * v * eta(v) * factors
  critical_speed: 0.2              # m/s; eta(v) = 1 / (1 + (v / v_c)^2): optimum at v = v_c
  saturation_pressure: 20000.0     # Pa; p_eff = p / (1 + p / p_sat)
  max_normal_angle_deg: 60.0       # faces turned further from the tool are not touched
  force_bandwidth: 8.0             # Hz; the force overlay passes |1 / (1 + i f / f_bw)|
  friction: 0.5                    # mu of the chatter factor 1 / (1 + (mu F_z / (S delta_c))^2)
  chatter_deflection: 0.008        # m, delta_c
  loading_speed: 0.012             # m/s; grit loading 1 / (1 + (v_l / v)^2) of the sweep speed v
  damage_impulse: 1500.0           # N s/m; F_z / v above it burns: 1 / (1 + (F_z / (v D_c))^n)
  damage_sharpness: 4.0            # n
  noise: 0.05                      # sigma of each contact path's factor on preston_k (clipped 2 sigma)
  noise_seed: 7                    # seed of that noise (one draw per contact path)

camera:
  frame_id: camera_color_optical_frame
  light_direction: [1.0, 0.3, 1.5]
  ambient: 0.6
  diffuse: 0.45
  specular: 0.0
