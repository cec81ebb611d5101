"""Contact paths on a joint-position interface (ROS-free): what the KUKA bridge streams to a
joint_trajectory_controller at the controller rate while the tool is on the part.

Per control period (dt s) the commanded joints are

    q_cmd(t) = q_ref(t) + J_v^+(q_ref) R_tool [o_x(t), o_y(t), d_n(t)]

- q_ref: the path's joint waypoints (the cell's path IK, sim/motion.py plan_contact) linearly
  interpolated in time;
- o_x, o_y: the oscillation overlay as the displacement the commanded Cartesian stiffness would
  give the force oscillation, x = F / S (core/paths/oscillation.py ProcessParameters
  .displacement_amplitudes), capped at ``max_offset``;
- d_n: the normal offset (into the surface, tool +z) of an admittance loop on the measured
  pressing force: a feed-forward F_d / k (k the expected contact stiffness, ramped in over
  ``ramp`` s) plus, from the end of the ramp on, the integral of the force error,
  d_i' = omega (F_d - F_meas) / k, i.e. a first-order force loop of bandwidth omega rad/s when
  the real contact stiffness is k. (Integrating during the ramp winds up on the measurement's
  delay, filter and drive lag, and overshoots at touch-down.)

Units: metres, radians, seconds, newtons. Arrays: q (7,), poses (4, 4) in world.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.core.paths.oscillation import LISSAJOUS_PHASE, ProcessParameters

#: lbr_fri_ros2_stack and kroshu/kuka_drivers: what each offers per arm namespace (the names
#: are relative to the arm's robot namespace). Sources in the README section "Swapping the sim
#: driver for a real KUKA bridge".
STACKS: dict[str, dict[str, object]] = {
    'lbr_fri_ros2_stack': {
        'trajectory_topic': 'joint_trajectory_controller/joint_trajectory',
        'state_topic': 'joint_states',
        'wrench': 'force_torque',           # geometry_msgs/WrenchStamped, estimated at the ee
        'wrench_topic': 'force_torque_broadcaster/wrench',
        'joint_prefix': '{ns}_A',            # robot_name is the joint prefix: lbr -> lbr_A1..A7
        'wrench_deadband': 2.0,              # N, lbr_system_config.yaml force_*_th
        'lifecycle': False,
        'update_rate': 100.0,                # Hz, lbr_controllers.yaml update_rate
    },
    'kuka_drivers': {
        'trajectory_topic': 'joint_trajectory_controller/joint_trajectory',
        'state_topic': 'joint_states',
        'wrench': 'external_torque',         # sensor_msgs/JointState, effort = tau_ext (Nm)
        'wrench_topic': 'external_torque_broadcaster/joint_states',
        'joint_prefix': 'joint_',
        'wrench_deadband': 0.0,
        'lifecycle': True,                   # robot_manager: configure, activate
        'update_rate': 100.0,                # Hz, ros2_controller_config.yaml update_rate
    },
}


def pressing_force(f_z: float, sign: float, deadband: float) -> float:
    """The pressing force (N, > 0 into the surface) from the measured ee-frame force z (N).

    ``sign``: -1 when the wrench is the external force on the robot (the part pushes the tool
    back along -z). ``deadband``: the estimator's threshold (lbr_fri_ros2_stack subtracts
    force_z_th from |f| and reports 0 below it), added back to a non-zero reading."""
    f = sign * f_z
    if f != 0.0 and deadband > 0.0:
        f += math.copysign(deadband, f)
    return f


def wrench_from_external_torques(jacobian: NDArray[np.float64], tau_ext: NDArray[np.float64],
                                 R_base_ee: NDArray[np.float64], damping: float = 0.2
                                 ) -> NDArray[np.float64]:
    """(6,) external wrench [f; m] on the ee in its own frame from external joint torques (7,)
    Nm: f = J^+T tau (damped pseudo-inverse, as lbr_fri_ros2 ft_estimator.cpp); jacobian (6, 7)
    in base axes at the ee, R_base_ee (3, 3). For kuka_drivers, which has no wrench broadcaster."""
    J = np.asarray(jacobian, float)
    JJt = J @ J.T + damping ** 2 * np.eye(6)
    w_base = np.linalg.solve(JJt, J @ np.asarray(tau_ext, float))
    R = np.asarray(R_base_ee, float)
    return np.concatenate([R.T @ w_base[:3], R.T @ w_base[3:]])


@dataclass(frozen=True)
class AdmittanceSettings:
    """stiffness: expected contact stiffness k (N/m); bandwidth: omega (rad/s); max_offset: |d_n|
    and overlay cap (m); ramp: feed-forward ramp-in (s)."""

    stiffness: float = 2500.0
    bandwidth: float = 15.0
    max_offset: float = 0.01
    ramp: float = 0.25


class ContactStream:
    """The joint command of a validated contact path at time t (s from contact start) given the
    measured pressing force. ``times`` (K,), ``q`` (K, 7), ``poses`` (K, 4, 4) world TCP,
    ``jpinv`` (K, 7, 3) position-Jacobian pseudo-inverses (world axes), as in
    sim/motion.py ContactPlan."""

    def __init__(self, times: NDArray, q: NDArray, poses: NDArray, jpinv: NDArray,
                 process: ProcessParameters, settings: AdmittanceSettings):
        self.t = np.asarray(times, float)
        self.q = np.asarray(q, float)
        self.poses = np.asarray(poses, float)
        self.jpinv = np.asarray(jpinv, float)
        self.p = process
        self.s = settings
        amp = np.minimum(process.displacement_amplitudes(), settings.max_offset)
        self.amp = amp                       # (3,) m along tool x, y, z (z always 0)
        self.d_i = 0.0                       # m, integral part of the normal offset
        self.last_offset = np.zeros(3)       # m, tool frame, last command

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def desired_force(self, t: float) -> float:
        """F_d(t), N: the normal force, plus the Lissajous second axis when it is tool z."""
        f = self.p.normal_force
        if self.p.oscillation == 'lissajous' and self.p.axes[1] == 2:
            f += self.p.amplitude_y * math.sin(2 * math.pi * self.p.frequency_y * t
                                               + LISSAJOUS_PHASE)
        return f

    def overlay(self, t: float) -> NDArray[np.float64]:
        """(3,) tool-frame tangential overlay offset at t, m (x = F / S along the plane axes)."""
        out = np.zeros(3)
        if self.p.oscillation == 'none':
            return out
        i0, i1 = self.p.axes
        if i0 < 2:
            out[i0] += self.amp[i0] * math.sin(2 * math.pi * self.p.frequency_x * t)
        if self.p.oscillation == 'lissajous' and i1 < 2:
            out[i1] += self.amp[i1] * math.sin(2 * math.pi * self.p.frequency_y * t
                                               + LISSAJOUS_PHASE)
        return out

    def step(self, t: float, dt: float, force: float) -> NDArray[np.float64]:
        """q_cmd (7,) at t (clamped to the path), after integrating the force error of the last
        period (dt s, measured pressing force ``force`` N)."""
        s = self.s
        f_d = self.desired_force(t)
        ff = min(1.0, t / s.ramp) if s.ramp > 0 else 1.0
        if ff >= 1.0:
            self.d_i += dt * s.bandwidth * (f_d - force) / s.stiffness
        d_n = ff * f_d / s.stiffness + self.d_i
        if abs(d_n) > s.max_offset:            # anti-windup: hold the integral at the cap
            d_n = math.copysign(s.max_offset, d_n)
            self.d_i = d_n - ff * f_d / s.stiffness
        tau = min(max(t, 0.0), self.duration)
        k = int(np.clip(np.searchsorted(self.t, tau, side='right') - 1, 0, len(self.t) - 2))
        w = (tau - self.t[k]) / (self.t[k + 1] - self.t[k])
        q_ref = (1 - w) * self.q[k] + w * self.q[k + 1]
        near = k if w < 0.5 else k + 1
        offset = self.overlay(tau)
        offset[2] = d_n
        self.last_offset = offset
        R = self.poses[near][:3, :3]
        return q_ref + self.jpinv[near] @ (R @ offset)


def linear_reference(q_from: NDArray, q_to: NDArray, duration: float, t: float
                     ) -> NDArray[np.float64]:
    """Joint-space straight line q_from -> q_to (7,) over ``duration`` s, sampled at t."""
    w = 1.0 if duration <= 0 else min(max(t / duration, 0.0), 1.0)
    return (1 - w) * np.asarray(q_from, float) + w * np.asarray(q_to, float)
