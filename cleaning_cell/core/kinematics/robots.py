"""Robot kinematic models: the KUKA LBR iiwa and the Puma 560 loaded from URDF into pinocchio.

The iiwa is the very URDF the sim loads (pybullet_data ``kuka_iiwa/model.urdf``); the Puma 560 is
the packaged ``data/puma560.urdf`` written from Corke's standard DH table. ROS-free.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

PACKAGE_DIR = Path(__file__).resolve().parents[2]  # .../cleaning_cell

#: Robot kinds known to the analytic reachability tests, keyed by the URDF ``<robot name>``.
KINDS = {'lbr_iiwa': 'iiwa', 'puma560': 'puma560'}
#: Flange (tool mounting) link per kind.
FLANGE_LINKS = {'iiwa': 'lbr_iiwa_link_7', 'puma560': 'puma_flange'}
#: Default home pose per kind, radians (Puma: Corke's nominal pose qn).
HOMES = {'iiwa': (0.0, 0.5, 0.0, -1.4, 0.0, 0.8, 0.0),
         'puma560': (0.0, np.pi / 4, -np.pi, 0.0, np.pi / 4, 0.0)}


def iiwa_urdf_path() -> str:
    """Absolute path of pybullet_data's ``kuka_iiwa/model.urdf`` (what the sim loads)."""
    import pybullet_data  # noqa: PLC0415 - only needed to locate the file

    return os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa/model.urdf')


def puma560_urdf_path() -> str:
    """Absolute path of the packaged Puma 560 URDF (``cleaning_cell/data/puma560.urdf``)."""
    return str(PACKAGE_DIR / 'data' / 'puma560.urdf')


def resolve_urdf(spec: str, root: str | os.PathLike | None = None) -> str:
    """Resolve a config ``urdf`` entry to an absolute path.

    ``pybullet_data:<rel>`` is relative to pybullet_data's folder, ``package:<rel>`` to the
    ``cleaning_cell`` Python package; anything else is a path (relative to ``root``, default
    the folder holding the package: the config layer passes the package root).

    Raises:
        ValueError: the file does not exist (names the spec and the resolved path).
    """
    if spec.startswith('pybullet_data:'):
        import pybullet_data  # noqa: PLC0415

        path = os.path.join(pybullet_data.getDataPath(), spec.split(':', 1)[1])
    elif spec.startswith('package:'):
        path = str(PACKAGE_DIR / spec.split(':', 1)[1])
    else:
        base = Path(root) if root is not None else PACKAGE_DIR.parent
        path = spec if os.path.isabs(spec) else str(base / spec)
    if not os.path.isfile(path):
        raise ValueError(f'URDF {spec!r} not found (resolved to {path})')
    return path


@dataclass
class RobotModel:
    """A fixed-base serial arm: pinocchio model + data, limits, flange, tool centre point.

    All poses are in the robot base frame (the URDF root link) unless named ``world``.
    The TCP is the flange frame translated by ``tcp_offset`` (m) along the flange z axis;
    the tool axis is the flange z axis.
    """

    name: str                        # 'cleaner', 'holder', 'iiwa', 'puma560', ...
    kind: str                        # 'iiwa' | 'puma560' | the URDF robot name
    urdf_path: str
    model: pin.Model
    flange_link: str
    tcp_offset: float                # m, along flange z
    T_world_base: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    home: NDArray[np.float64] | None = None
    data: pin.Data = field(init=False, repr=False)
    flange_id: int = field(init=False)
    tcp_id: int = field(init=False)

    def __post_init__(self) -> None:
        if not self.model.existFrame(self.flange_link):
            raise ValueError(f'{self.urdf_path}: no link {self.flange_link!r} '
                             f'(links: {[f.name for f in self.model.frames]})')
        self.flange_id = self.model.getFrameId(self.flange_link)
        fl = self.model.frames[self.flange_id]
        placement = fl.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, self.tcp_offset]))
        self.tcp_id = self.model.addFrame(
            pin.Frame('tcp', fl.parentJoint, self.flange_id, placement, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        self.T_world_base = np.asarray(self.T_world_base, float).reshape(4, 4)
        if self.home is None:
            self.home = np.clip(np.zeros(self.nq), self.lower, self.upper)
        self.home = self._q(self.home)

    # --- model facts (read from the URDF) ---------------------------------------------------
    @property
    def nq(self) -> int:
        """Number of joints."""
        return int(self.model.nq)

    @property
    def joint_names(self) -> list[str]:
        """URDF joint names, in q order."""
        return [str(n) for n in self.model.names[1:]]

    @property
    def lower(self) -> NDArray[np.float64]:
        """(nq,) lower joint limits, rad."""
        return np.array(self.model.lowerPositionLimit, float)

    @property
    def upper(self) -> NDArray[np.float64]:
        """(nq,) upper joint limits, rad."""
        return np.array(self.model.upperPositionLimit, float)

    @property
    def velocity_limits(self) -> NDArray[np.float64]:
        """(nq,) joint velocity limits, rad/s."""
        return np.array(self.model.velocityLimit, float)

    def within_limits(self, q: ArrayLike, tol: float = 1e-9) -> bool:
        """True if every joint of q (nq,) is inside [lower - tol, upper + tol]."""
        q = self._q(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    # --- kinematics -----------------------------------------------------------------------
    def _q(self, q: ArrayLike) -> NDArray[np.float64]:
        q = np.asarray(q, float).reshape(-1)
        if q.shape != (self.nq,):
            raise ValueError(f'{self.name}: q must have shape ({self.nq},), got {q.shape}')
        return q

    def _placement(self, q: ArrayLike, frame_id: int) -> NDArray[np.float64]:
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return np.array(self.data.oMf[frame_id].homogeneous)

    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """(4, 4) TCP pose in the robot base frame for joint angles q (nq,), rad."""
        return self._placement(q, self.tcp_id)

    def fk_flange(self, q: ArrayLike) -> NDArray[np.float64]:
        """(4, 4) flange pose in the robot base frame."""
        return self._placement(q, self.flange_id)

    def fk_world(self, q: ArrayLike) -> NDArray[np.float64]:
        """(4, 4) TCP pose in the world frame (base pose from the config)."""
        return self.T_world_base @ self.fk(q)

    def jacobian(self, q: ArrayLike, frame: str = 'tcp') -> NDArray[np.float64]:
        """(6, nq) Jacobian [linear; angular] of the TCP (or ``'flange'``) in base-frame axes."""
        fid = self.tcp_id if frame == 'tcp' else self.flange_id
        return np.array(pin.computeFrameJacobian(self.model, self.data, self._q(q), fid,
                                                 pin.LOCAL_WORLD_ALIGNED))

    def joint_origins(self, q: ArrayLike) -> NDArray[np.float64]:
        """(nq, 3) positions of the joint frames in the base frame, metres."""
        pin.forwardKinematics(self.model, self.data, self._q(q))
        return np.array([self.data.oMi[i].translation for i in range(1, self.nq + 1)])

    def joint_axes(self, q: ArrayLike) -> NDArray[np.float64]:
        """(nq, 3) joint rotation axes (joint-frame z, as in both URDFs) in the base frame."""
        pin.forwardKinematics(self.model, self.data, self._q(q))
        return np.array([self.data.oMi[i].rotation[:, 2] for i in range(1, self.nq + 1)])


def build_robot(urdf_path: str, name: str, tcp_offset: float = 0.0,
                T_world_base: ArrayLike | None = None, home: ArrayLike | None = None,
                flange_link: str | None = None) -> RobotModel:
    """A RobotModel from a URDF path (no meshes needed). ``kind`` comes from ``<robot name>``."""
    try:
        model = pin.buildModelFromUrdf(urdf_path)
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f'{urdf_path}: pinocchio could not load the URDF: {exc}') from None
    kind = KINDS.get(model.name, model.name)
    flange = flange_link or FLANGE_LINKS.get(kind)
    if flange is None:
        raise ValueError(f'{urdf_path}: unknown robot {model.name!r}; pass flange_link')
    if home is None and kind in HOMES:
        home = HOMES[kind]
    return RobotModel(name=name, kind=kind, urdf_path=urdf_path, model=model,
                      flange_link=flange, tcp_offset=float(tcp_offset),
                      T_world_base=np.eye(4) if T_world_base is None else T_world_base,
                      home=None if home is None else np.asarray(home, float))


