"""The ports the job talks through: small interfaces that an in-process adapter (the sim and
core called directly) and a DDS adapter (clients of the nodes) both implement.

Arrays: joint positions (7,) rad in joint order 1..7; poses (4, 4) in ``world``, metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

ARMS = ('holder', 'cleaner')


@dataclass
class CommandResult:
    """The driver's answer to one command (``driver/result``): outcome 'succeeded' |
    'refused' | 'aborted'; reason ('' on success); duration (s); peak_force (N)."""

    outcome: str
    reason: str = ''
    duration: float = 0.0
    peak_force: float = 0.0
    values: dict[str, object] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.outcome == 'succeeded'


class Arms(Protocol):
    """Drive the two arms (the driver contract of ARCHITECTURE §3, seen from the executor)."""

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        """(7,) rad, the arm's measured joint positions now."""

    def move_joints(self, arm: str, times: NDArray[np.float64],
                    positions: NDArray[np.float64]) -> CommandResult:
        """Joint trajectory: times (K,) s from now (> 0), positions (K, 7) rad; blocks until
        the driver's result."""

    def contact_path(self, times: NDArray[np.float64], poses: NDArray[np.float64],
                     process: object) -> CommandResult:
        """Contact path: times (K,) s, TCP poses (K, 4, 4) in world, with process parameters;
        the driver approaches and retracts along the tool axis. Blocks until the result."""

    def stop(self) -> str:
        """Stop whatever runs now (``driver/stop``); what was stopped."""


@dataclass
class FreeMotion:
    """A planned free-space joint motion: times (K,) s from its start, q (K, 7) rad (q[0] =
    the start), ``method`` ('straight' | an OMPL planner name), planning_time (s)."""

    ok: bool
    times: NDArray[np.float64]
    q: NDArray[np.float64]
    method: str = 'straight'
    planning_time: float = 0.0
    reason: str = ''


class FreeMotions(Protocol):
    """Collision-checked free-space motions of one arm while the other stands still."""

    def path_valid(self, arm: str, q: NDArray[np.float64], q_other: NDArray[np.float64],
                   tool_contact_first: float = 0.0) -> tuple[bool, int, str]:
        """Is the joint path q (K, 7) clear along its linear interpolation? (ok, first bad
        sample, reason)."""

    def plan(self, arm: str, q_from: NDArray[np.float64], q_to: NDArray[np.float64],
             q_other: NDArray[np.float64], tool_contact_first: float = 0.0) -> FreeMotion:
        """A clear, timed motion q_from -> q_to (straight when clear, else planned)."""

    def set_grasp(self, T_flange_part: NDArray[np.float64]) -> None:
        """The part's pose in the holder's flange (the grasp as observed)."""
