# The cell: one source of truth for every pose, shared by the sim, the planner's kinematics and the
# nodes. Units: metres, radians (angles named *_deg are degrees), seconds, newtons.
# Frames (REP-103): world = table top centre, z up.
world:
  table_size: [1.6, 1.6, 0.05]       # x, y, thickness; the top face is z = 0

robots:
  cleaner:
    urdf: pybullet_data:kuka_iiwa/model.urdf   # "pybullet_data:<rel>" or "package:<rel>" or a path
    base_xyz: [0.0, -0.55, 0.0]                # robot base frame in world
    base_rpy: [0.0, 0.0, 1.5707963267948966]   # faces +y, toward the part
    flange_link: lbr_iiwa_link_7
    joint_prefix: cleaner_joint_               # ROS joint names: cleaner_joint_1..7
    home: [-0.96, 0.34, 0.36, -1.24, 0.83, 1.66, -0.04]   # tool above the presented bowl
    # LBR iiwa 14 R820 data sheet (the URDF's 10 rad/s is not the robot's)
    velocity_limits_deg_s: [85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]
    # the data sheet gives no joint accelerations; 300 deg/s^2 on every joint is a moderate
    # value for the LBR iiwa 14 (KUKA's own planners use a fraction of the peak)
    acceleration_limits_deg_s2: [300.0, 300.0, 300.0, 300.0, 300.0, 300.0, 300.0]
  holder:
    urdf: pybullet_data:kuka_iiwa/model.urdf
    base_xyz: [0.0, 0.55, 0.0]
    base_rpy: [0.0, 0.0, -1.5707963267948966]  # faces -y
    flange_link: lbr_iiwa_link_7
    joint_prefix: holder_joint_
    home: [1.69, -1.62, -1.66, -2.04, 0.97, 0.8, 0.0]     # bowl opening to camera and cleaner
    velocity_limits_deg_s: [85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]
    # the data sheet gives no joint accelerations; 300 deg/s^2 on every joint is a moderate
    # value for the LBR iiwa 14 (KUKA's own planners use a fraction of the peak)
    acceleration_limits_deg_s2: [300.0, 300.0, 300.0, 300.0, 300.0, 300.0, 300.0]

tool:                                # the abrasive tool on the cleaner's flange
  tip_diameter: 0.04                 # m; tip area a_m = pi d^2 / 4
  length: 0.10                       # m, flange face to tool face
  flange_offset: 0.045               # m, link_7 origin to the media flange (iiwa 14: 0.126 from wrist)
  tilt_tolerance_deg: 10.0           # tool axis within this cone of the inward surface normal

grasp:                               # the part frame in the holder's link_7 frame
  xyz: [0.0, 0.0, 0.09]
  rpy: [0.0, 0.0, 0.0]

camera:                              # fixed RGB-D camera, Kinect-like
  width: 640
  height: 480
  fx: 525.0
  fy: 525.0
  cx: 319.5
  cy: 239.5
  eye: [1.1, 0.0, 1.1]               # optical centre in world
  target: [0.0, 0.0, 0.45]           # looks at this point; image up is world +z
  near: 0.2
  far: 3.0
  depth_noise_sigma_at_1m: 0.0015    # m; sigma(z) = sigma_at_1m * z^2 (structured-light model)
  seed: 7

reachability:
  method: fast                       # fast | exact
  exact_seeds: 12                    # random restarts of the numerical IK (plus the home pose)
  exact_position_tol: 1.0e-4         # m
  exact_seed: 3                      # RNG seed for restarts
  joint_margin_deg: 5.0              # every joint kept this far inside its limits: reachability
                                     # (fast and exact) and the contact-path IK

motion_planning:                     # free-space repositioning moves (core/motion/free_motion.py)
  planner: RRTConnect                # OMPL geometric planner when the straight joint line collides
  time_limit: 2.0                    # s per query
  simplify: true                     # shortcut the planner's path (og.PathSimplifier)
  seed: 11                           # OMPL RNG seed: identical queries give identical paths
  max_step: 0.01                     # m; no tracked point moves more between collision checks
  collision_margin: 0.005            # m; free moves keep this far from everything
  velocity_scale: 0.5                # fraction of robots.<arm>.velocity_limits_deg_s
  acceleration_scale: 1.0            # fraction of robots.<arm>.acceleration_limits_deg_s2
  sample_dt: 0.04                    # s between trajectory points (the sim interpolates linearly)
  # joints stay reachability.joint_margin_deg (default 5) inside their limits; override here
  # with joint_margin_deg

observation:                         # where the holder shows the part to the camera
  # holder joint configurations (rad), one per view; the first is robots.holder.home (the
  # opening of the demo bowl to the camera), the others turn its outside to the camera (the
  # first three views together see 96 % of the demo bowl shell's triangles, all four 98.9 %).
  # A part uses the first parts.yaml `observation_views` of them (default 1); perception fuses
  # the views.
  views:
    - [1.69, -1.62, -1.66, -2.04, 0.97, 0.8, 0.0]
    - [1.69, -1.62, -1.66, -2.04, 2.57, 2.0, -1.5]
    - [1.69, -1.62, -1.66, -2.04, 2.57, 2.0, 1.5]
    - [1.69, -1.62, -1.66, -2.04, -0.63, 0.2, 0.0]
