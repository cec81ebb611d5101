"""The grasp fused over views: the part sits rigidly in the holder's gripper, so every view's
ICP pose, expressed in the holder's flange frame, estimates the same transform T_flange_part.

A single view of the demo bowl localises to 2-3 mm and about 1 deg; the error depends on the
view (what of the part the camera sees: ICP slides along what a partial view leaves
unconstrained), so the views' errors point different ways and their mean is several times
closer than any one of them (measured on the demo: 0.65 mm / 0.33 deg for three views, against
2.0-3.3 mm / 0.5-1.0 deg per view). The mean is the translation mean and the chordal L2 mean
of the rotations (scipy ``Rotation.mean``). A view whose estimate lies farther than the slip
tolerance from the mean so far starts the mean afresh (the part moved in the gripper).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

Mat4 = NDArray[np.float64]


@dataclass
class GraspFusion:
    """Running mean of the grasp T_flange_part (4, 4) over views.

    Args:
        slip_distance: m; a view's grasp farther than this from the mean restarts it.
        slip_angle: rad; the same for the rotation.
    """

    slip_distance: float = 0.01
    slip_angle: float = math.radians(3.0)
    grasps: list[Mat4] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not (self.slip_distance > 0 and self.slip_angle > 0):
            raise ValueError(f'slip tolerances must be > 0, got {self.slip_distance!r} m, '
                             f'{self.slip_angle!r} rad')

    @property
    def n_views(self) -> int:
        return len(self.grasps)

    def mean(self) -> Mat4:
        """The fused grasp (4, 4). Raises ValueError before any view."""
        if not self.grasps:
            raise ValueError('no view fused yet')
        G = np.asarray(self.grasps, float)
        out = np.eye(4)
        out[:3, :3] = Rotation.from_matrix(G[:, :3, :3]).mean().as_matrix()
        out[:3, 3] = G[:, :3, 3].mean(axis=0)
        return out

    def add(self, T_flange_part: ArrayLike) -> tuple[Mat4, str]:
        """Fuse one view's grasp (4, 4); returns (the fused grasp, a note: '' or why the mean
        restarted)."""
        g = np.asarray(T_flange_part, float).reshape(4, 4)
        note = ''
        if self.grasps:
            m = self.mean()
            dist = float(np.linalg.norm(g[:3, 3] - m[:3, 3]))
            ang = float(Rotation.from_matrix(m[:3, :3].T @ g[:3, :3]).magnitude())
            if dist > self.slip_distance or ang > self.slip_angle:
                note = (f'grasp {dist * 1000:.1f} mm / {math.degrees(ang):.1f} deg from the mean '
                        f'of {len(self.grasps)} view(s): the part moved in the gripper, the '
                        'mean starts again')
                self.grasps = []
        self.grasps.append(g)
        return self.mean(), note

    def reset(self) -> None:
        self.grasps = []
