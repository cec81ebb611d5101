# Operation-parameter learning (§VIII): what cleaning_cell.tools.learn_parameters learns and how.
# The values not learned come from process.yaml (or the tool's --process-file). Units: m/s, N,
# N/m, Hz. Every bound is checked against the controller limits (core/paths/oscillation.py LIMITS, what
# the driver validates process.* with) and normal_force against force_limit: a bound the driver
# would refuse is an error naming it, so no experiment is ever refused for its parameters.
learning:
  part: test_coupon        # parts.yaml part the experiments run on (one stroke each)
  force_limit: 40.0        # N, the part's normal-force limit (the coupon's paint and substrate)
  objective: c_p           # c_p (C_p of §VII per stroke) | rate (stained area cleaned per second)
  n_explore: 8             # Latin-hypercube exploration experiments
  n_exploit: 10            # N, GP-chosen exploitation experiments (the paper's N = 10)
  y_th: 0.60               # Y_th, the desired C_p (the paper's 0.60)
  p_th: 0.10               # P_th, least P(C_p >= Y_th) of a candidate (the paper's 0.10)
  seed: 1                  # seeds the hypercube, the candidate sets and the GP restarts
  n_candidates: 4000       # dense candidate set per exploitation step
  parameters:              # name: [lo, hi], or {bounds: [lo, hi], tied: [fields set equal]}
    speed: {bounds: [0.005, 0.08], scale: log}              # v, m/s (dwell ~ 1 / v)
    normal_force: [2.0, 30.0]                               # F_z, N
    stiffness_x: {bounds: [500.0, 5000.0], tied: [stiffness_y]}   # S_x = S_y, N/m
    frequency_x: [1.0, 15.0]                                # f_x, Hz
    amplitude_x: {bounds: [2.0, 45.0], tied: [amplitude_y]}       # F_x = F_y, N
  stroke:                  # the experiment's stroke on the coupon, part frame (m)
    start: [-0.08, 0.0]
    end: [0.08, 0.0]
    n_poses: 41
    half_width: 0.02       # = the tool radius: the region under the tool face
    margin: 0.02
