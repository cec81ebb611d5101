# Setup planner (paper §III-V): the configuration space of setups, the cost model, candidate
# sampling and the search. One file, two readers:
#   - the setup_planner node: `--ros-args --params-file config/planner.yaml` (nested keys become
#     dotted parameter names: cost.setup_time, sampling.method, ...);
#   - core code: load_config('planner.yaml').section('setup_planner.ros__parameters').
# Units: metres, seconds, radians; names ending in _deg are degrees.
setup_planner:
  ros__parameters:
    # Setups are part poses T_world_part = T_world_region Trans(x, y, z) Rz(alpha) Ry(beta)
    # Rx(gamma) T_rest (cleaning_cell/core/setups/setup_space.py). Default: the paper's x, y in
    # [0, 1 m], alpha in [0, 2 pi), the region centred on the table between the two arms, the
    # part frame 0.30 m above the table, upright. Axes may be added (z, beta, gamma).
    space:
      axes: ['x', 'y', 'alpha']        # quoted: ROS reads a bare y as a boolean
      lo: [0.0, 0.0, 0.0]
      hi: [1.0, 1.0, 6.283185307179586]
      periodic: [false, false, true]
      region_xyz: [-0.5, -0.5, 0.0]     # the region's corner in world
      region_rpy: [0.0, 0.0, 0.0]
      rest_xyz: [0.0, 0.0, 0.30]        # the part frame relative to the sampled point
      rest_rpy: [0.0, 0.0, 0.0]

    # Cost model (§III): T = q t_s + sum over setups and passes of (area / (w v) + t_r), where
    # pass k of a setup sweeps its patches needing >= k passes; w = tip_diameter (cell.yaml
    # tool.tip_diameter unless cost.tip_diameter is set) x (1 - overlap).
    cost:
      setup_time: 30.0                  # s, t_s: holder move + re-localisation
      overlap: 0.2                      # fraction of the tip width shared by adjacent lines
      reposition_time: 10.0             # s per pass: approach, retract, jumps between patches

    # Candidate setups (§IV). method: fine_uniform | hierarchical | random.
    # descent (Table I): none | C_XY | CA_XY | C_XY_A | CA_XY_A | C_XYA | CA_XYA
    # (C = conservative scoring, CA = conservative then absolute; _A = then alpha alone;
    # XYA = x, y and alpha together).
    sampling:
      method: hierarchical
      fine_step: 0.05                   # m, fine grid step of translation axes (also the
      fine_step_deg: 10.0               #   finest hierarchical level), and of rotation axes
      coarse_counts: [3, 3, 6]          # first hierarchical grid, points per axis (alpha
                                        #   every 60 deg: on the 10 deg lattice, see README)
      refine_order: ['x', 'y', 'alpha'] # axes whose spacing is halved in turn
      descent: CA_XY
      descent_step: 0.05                # m per descent step along translation axes
      descent_step_deg: 10.0            # deg per descent step along rotation axes
      descent_max_iter: 100             # most steps per descent phase
      max_rfc: 20000                    # hierarchical sampling stops after this many calls
      keep: visited                     # refined (the paper: descent end points) | visited
                                        #   (every setup evaluated; same calls, see README)
      random_seed: 0
      random_max_samples: 200           # random sampling gives up after this many samples

    # Setup planner (§V). solver: auto (MILP, then branch-and-bound unless the MILP proved the
    # optimum; the cheaper plan wins) | milp | branch_and_bound.
    search:
      solver: auto
      time_limit: 60.0                  # s, T_max of a whole plan call (sampling, solvers):
                                        # a bound, set so that sampling (seeded) finishes
                                        # on a loaded 2-core machine (about 5-20 s) and the
                                        # plan does not depend on the machine's speed
      guiding: true                     # branch by cleaning rate (Alg. 2 step 5)
      pruning: true                     # prune by the lower bound (Alg. 2 step 4)
      forced_move: true                 # a patch only one setup reaches forces that setup
      bound: strong                     # paper (t_s + min t_e) | strong (admissible, tighter)
      branching: element                # all (the paper) | element (fewest-option patch)
      confirm: exact                    # none | exact: re-check the plan by numerical IK
      confirm_rounds: 3                 # most replans after the exact check drops a patch
      confirm_collision: false          # true: the exact check also needs its IK solution
                                        # clear of the holder, the part and the table (the
                                        # cell's collision model, tool face allowed). Off: with
                                        # one IK solution per vertex it refutes patches the
                                        # path IK reaches clear (demo_bowl_single: 20 % of the
                                        # stain left uncoverable); see the README

    # Where candidate setups are evaluated (README "Setup planning on more cores"): serial (this
    # process) | processes (local worker processes) | dask (a dask.distributed cluster). The
    # plan is the same whichever evaluates (the setups of a grid or a hierarchical level are
    # independent; results are read in the serial order).
    executor:
      kind: serial
      workers: 0                        # processes, or dask's LocalCluster: 0 = one per core
      scheduler: ''                     # dask: the scheduler, tcp://host:8786; '' = start a
                                        #   LocalCluster of `workers` processes on this host
      min_unit: 16                      # fewest setups per work unit (per-task overhead < 10 %)
      unit_size: 0                      # setups per work unit; 0 = about 4 units per worker

    # The holding arm must present the part: a setup whose flange pose (through cell.yaml
    # grasp) has no IK solution on the holder reaches nothing.
    holder:
      check: true
      ik_seeds: 4                       # random restarts of the holder pose IK

    # Node only.
    part: demo_bowl                     # parts.yaml part whose mesh the stain map refers to
    part_folder: ''                     # or a prepared part folder (prepare_part output)
    mesh_file: ''                       # or a mesh file (triangle index = patch id)
    plan_on_stain: false                # plan whenever a new stain map arrives
