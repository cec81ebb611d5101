# Default process parameters (§VIII): they travel with every contact path to the driver, set as
# its process.* ROS parameters before the path starts (ARCHITECTURE §3). The parameter-learning
# work replaces them with learned values. Units: m/s, N, N/m, Nm/rad, Hz.
# Limits (the driver contract, KUKA Sunrise impedance): speed 0.001-0.5 m/s, normal_force 0-100 N,
# stiffness_x/y/z 0-5000 N/m, stiffness_rot 0-300 Nm/rad, damping 0.1-1, frequency 0-15 Hz,
# amplitude 0-50 N.
# The paper's bowl experiment (§IX-B) found f_x = 7 Hz, S_x = S_y = 5000 N/m, F_x = F_y = 30 N,
# F_z = 10 N and v = 0.3 of the maximum speed; v here is in m/s. A 30 N Lissajous at 7 Hz drives
# the simulated arm past its joint speed limits at some poses (the driver aborts the path), so
# the default is a 20 N sine at 7 Hz; parameter learning explores the rest.
part:
  force_limit: 40.0       # N, the part's damage limit: the trajectory generator sends no contact
                          # path with a higher normal_force (learning.yaml bounds it the same)
process:
  speed: 0.02             # v, m/s along the path (also the setup planner's cost model v)
  normal_force: 10.0      # F_z, N along the tool axis
  stiffness_x: 5000.0     # S_x, N/m
  stiffness_y: 5000.0     # S_y, N/m
  stiffness_z: 2000.0     # N/m along the tool axis
  stiffness_rot: 300.0    # Nm/rad
  damping: 0.7            # Lehr damping ratio
  oscillation: sine       # none | sine | lissajous
  plane: xy               # oscillation plane in the tool frame: xy | xz | yz
  frequency_x: 7.0        # f_x, Hz (first plane axis)
  frequency_y: 2.8        # f_y, Hz (second plane axis, Lissajous only); 5:2 closes the figure
  amplitude_x: 20.0       # F_x, N
  amplitude_y: 20.0       # F_y, N
