"""The cell's collision model: both LBR iiwa, the tool, the grasped part and the table in one
pinocchio GeometryModel checked with coal (ROS-free).

One pinocchio model holds both arms (``pin.appendModel``: q = [q_holder (7,), q_cleaner (7,)],
rad), each at its cell.yaml base pose. The arm links are the convex hulls of the URDF's
``meshes/link_N.stl`` (what PyBullet collides), the tool is two coal cylinders on the cleaner's
link_7 (a thin ``tool tip`` disc at the face and the ``tool shank`` above it), the part is the
full mesh as a ``BVHModelOBBRSS`` on the holder's link_7 through the grasp, the table a coal Box
whose top face is z = 0. Which pairs may touch is written once, in :data:`ALLOWED_PAIRS` and
:data:`CONTACT_PAIRS`. ``is_valid`` runs pinocchio's broad phase (a coal dynamic AABB tree) over
the same pairs, margins and activations as the pairwise reference (``is_valid_pairwise``).
Units: metres, radians.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

ARMS = ('holder', 'cleaner')                  # q order of the combined model
N_JOINTS = 7
LINKS = tuple(f'link_{i}' for i in range(N_JOINTS + 1))
#: Thickness (m) of the tool-face disc that alone may touch the part in contact (the sim allows
#: contact up to sim.yaml tool.face_band = 6 mm behind the face).
TOOL_TIP_THICKNESS = 0.004


def _allowed_pairs() -> frozenset[frozenset[str]]:
    pairs = [(f'{arm} {LINKS[i]}', f'{arm} {LINKS[i + 1]}')            # adjacent links
             for arm in ARMS for i in range(N_JOINTS)]
    # links two apart: within the joint limits their meshes stay >= 30 mm apart (sampled in
    # test_collision.py), but the convex hulls of link_5 and link_7 overlap near joint 6's
    # limits (the wrist poses of contact paths), so they are not checked
    pairs += [(f'{arm} {LINKS[i]}', f'{arm} {LINKS[i + 2]}')
              for arm in ARMS for i in range(N_JOINTS - 1)]
    pairs += [('part', 'holder link_6'), ('part', 'holder link_7')]     # the grasp
    pairs += [(tool, f'cleaner {link}') for tool in ('tool tip', 'tool shank')
              for link in ('link_6', 'link_7')]                           # the tool mount
    pairs += [('tool tip', 'tool shank')]                                 # one rigid body
    pairs += [('table', f'{arm} {link}') for arm in ARMS for link in ('link_0', 'link_1')]
    pairs += [('holder link_0', 'cleaner link_0')]                        # both fixed
    return frozenset(frozenset(p) for p in pairs)


#: Pairs that may always touch (the single list of allowed contacts, as in the sim's world.py).
ALLOWED_PAIRS = _allowed_pairs()
#: Pairs that may touch only when the caller says the tool is in contact (``tool_contact``).
CONTACT_PAIRS = frozenset({frozenset(('tool tip', 'part'))})
#: Pairs whose security margin is dropped in contact (the shank sits just above the face).
CONTACT_NO_MARGIN = frozenset({frozenset(('tool shank', 'part'))})


@dataclass(frozen=True)
class CellGeometry:
    """What the collision model needs of the cell (cell.yaml: ``settings.motion``): each arm's
    URDF path and (4, 4) base pose in world, the tool (tip radius, length, flange offset, m)
    and the table's size (3,) m (its top at z = 0)."""

    urdf: dict[str, str]
    T_world_base: dict[str, NDArray[np.float64]]
    tool_radius: float
    tool_length: float
    tool_offset: float
    table_size: tuple[float, float, float]

    def __post_init__(self) -> None:
        if min(self.table_size) <= 0:
            raise ValueError(f'table size must be > 0, got {list(self.table_size)}')
        if self.tool_length < 2 * TOOL_TIP_THICKNESS:
            raise ValueError(f'tool length {self.tool_length} m under twice the tip thickness '
                             f'{TOOL_TIP_THICKNESS} m')
        missing = [a for a in ARMS if a not in self.urdf or a not in self.T_world_base]
        if missing:
            raise ValueError(f'no URDF or base pose for arm(s) {missing}')


def _arm_geometry(path: str, arm: str) -> tuple[pin.Model, pin.GeometryModel]:
    """One arm's model and collision geometry (convex hulls) with names ``<arm>_lbr_iiwa_*``."""
    folder = os.path.dirname(path)
    with open(path, encoding='utf-8') as fh:
        xml = fh.read()
    xml = re.sub(r'"lbr_iiwa_', f'"{arm}_lbr_iiwa_', xml)  # unique names in the joint model
    xml = re.sub(r'filename="(?!/)([^"]+)"',
                 lambda m: f'filename="{os.path.join(folder, m.group(1))}"', xml)
    model = pin.buildModelFromXML(xml)
    geom = pin.buildGeomFromUrdfString(model, xml, pin.COLLISION, package_dirs=[folder])
    for obj in geom.geometryObjects:
        mesh = obj.geometry
        if isinstance(mesh, coal.BVHModelBase):
            mesh.buildConvexHull(True, 'Qt')
            obj.geometry = mesh.convex
        obj.name = f'{arm} ' + obj.name.split('lbr_iiwa_', 1)[1].rsplit('_', 1)[0]
    return model, geom


class CellCollision:
    """Collision checks of the whole cell for a pair of arm configurations.

    Args:
        cell: the cell's arms, tool and table (:class:`CellGeometry`).
        vertices: (V, 3) part mesh in the part frame, metres.
        faces: (F, 3) triangle vertex indices.
        T_flange_part: (4, 4) the part frame in the holder's link_7 frame (the grasp).
        margin: security margin (m): pairs closer than this count as colliding (the tool tip and
            the part never get a margin; the shank and the part lose it in contact).
    """

    def __init__(self, cell: CellGeometry, vertices: ArrayLike, faces: ArrayLike,
                 T_flange_part: ArrayLike, margin: float = 0.0):
        V = np.ascontiguousarray(vertices, float)
        F = np.ascontiguousarray(faces, np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3:
            raise ValueError(f'vertices: expected (V, 3), got {V.shape}')
        if F.ndim != 2 or F.shape[1] != 3 or len(F) < 1:
            raise ValueError(f'faces: expected (F, 3), got {F.shape}')
        if F.min() < 0 or F.max() >= len(V):
            raise ValueError(f'faces: indices outside [0, {len(V)})')
        self.vertices = V
        model, geom = pin.Model(), pin.GeometryModel()
        for arm in ARMS:
            m, g = _arm_geometry(cell.urdf[arm], arm)
            T = np.asarray(cell.T_world_base[arm], float)
            model, geom = pin.appendModel(model, m, geom, g, 0, pin.SE3(T))
        self.model = model
        self.data = model.createData()
        self.lower = {a: np.array(model.lowerPositionLimit[7 * i:7 * i + 7])
                      for i, a in enumerate(ARMS)}
        self.upper = {a: np.array(model.upperPositionLimit[7 * i:7 * i + 7])
                      for i, a in enumerate(ARMS)}
        self.flange_joint = {a: model.getJointId(f'{a}_lbr_iiwa_joint_7') for a in ARMS}
        self.arm_joints = {a: [model.getJointId(f'{a}_lbr_iiwa_joint_{k}')
                               for k in range(1, 8)] for a in ARMS}
        # link_7 frame in its joint frame (identity for this URDF, kept general)
        self.joint_flange = {a: model.frames[model.getFrameId(f'{a}_lbr_iiwa_link_7')].placement
                             for a in ARMS}
        self.tool_radius = float(cell.tool_radius)
        self.tool_length = float(cell.tool_length)
        self.tool_offset = float(cell.tool_offset)
        self.flange_tcp = {'cleaner': pin.SE3(np.eye(3), np.array(
            [0.0, 0.0, self.tool_offset + self.tool_length])), 'holder': pin.SE3.Identity()}
        j7 = self.flange_joint['cleaner']
        shank = self.tool_length - TOOL_TIP_THICKNESS
        for name, length, z in (
                ('tool shank', shank, self.tool_offset + shank / 2),
                ('tool tip', TOOL_TIP_THICKNESS,
                 self.tool_offset + self.tool_length - TOOL_TIP_THICKNESS / 2)):
            place = self.joint_flange['cleaner'] * pin.SE3(np.eye(3), np.array([0.0, 0.0, z]))
            geom.addGeometryObject(pin.GeometryObject(
                name, j7, place, coal.Cylinder(self.tool_radius, length)))
        size = list(cell.table_size)
        geom.addGeometryObject(pin.GeometryObject(
            'table', 0, pin.SE3(np.eye(3), np.array([0.0, 0.0, -size[2] / 2])),
            coal.Box(*size)))
        part = coal.BVHModelOBBRSS()
        part.beginModel(len(F), len(V))
        part.addVertices(V)
        part.addTriangles(F)
        part.endModel()
        self._T_flange_part = np.eye(4)
        geom.addGeometryObject(pin.GeometryObject(
            'part', self.flange_joint['holder'], pin.SE3.Identity(), part))
        self.geom = geom
        self.names = [o.name for o in geom.geometryObjects]
        self._id = {n: i for i, n in enumerate(self.names)}
        cleaner_side = {n for n in self.names if n.startswith(('cleaner', 'tool'))}
        for i in range(len(self.names)):
            for j in range(i + 1, len(self.names)):
                if frozenset((self.names[i], self.names[j])) not in ALLOWED_PAIRS:
                    geom.addCollisionPair(pin.CollisionPair(i, j))
        # pinocchio keeps its own pair order: index everything by it
        self._pairs = [(int(cp.first), int(cp.second)) for cp in geom.collisionPairs]
        self._contact_idx: list[int] = []
        self._no_margin_idx: list[int] = []
        self._distance_pairs: list[int] = []
        for k, (i, j) in enumerate(self._pairs):
            key = frozenset((self.names[i], self.names[j]))
            if key in CONTACT_PAIRS:
                self._contact_idx.append(k)
            if key in CONTACT_NO_MARGIN:
                self._no_margin_idx.append(k)
            if ((self.names[i] in cleaner_side) != (self.names[j] in cleaner_side)
                    and 'tool tip' not in key):
                self._distance_pairs.append(k)
        # pairs a motion of one arm cannot change (neither object on that arm)
        side = {n: ('cleaner' if n.startswith(('cleaner', 'tool')) else
                    'holder' if n.startswith(('holder', 'part')) else 'world')
                for n in self.names}
        self._static_idx = {arm: [k for k, (i, j) in enumerate(self._pairs)
                                  if arm not in (side[self.names[i]], side[self.names[j]])]
                            for arm in ARMS}
        self._distance_ij = np.array([self._pairs[k] for k in self._distance_pairs]).T
        self.geom_data = pin.GeometryData(geom)  # placements and distances
        self._datas: dict[tuple[float, bool], pin.GeometryData] = {}
        self._managers: dict[tuple[float, bool, str | None], object] = {}
        self._sphere_centre, radius = [], []
        for obj in geom.geometryObjects:
            obj.geometry.computeLocalAABB()
            self._sphere_centre.append(np.array(obj.geometry.aabb_center))
            radius.append(float(obj.geometry.aabb_radius))
        self._sphere_radius = np.array(radius)
        self.margin = margin
        self.set_grasp(T_flange_part)
        self._q = np.zeros(model.nq)

    # ------------------------------------------------------------------ settings
    @property
    def margin(self) -> float:
        """Default security margin, m (>= 0)."""
        return self._margin

    @margin.setter
    def margin(self, value: float) -> None:
        self._margin = self._check_margin(value)

    @staticmethod
    def _check_margin(value: float) -> float:
        if not 0.0 <= value <= 0.2:
            raise ValueError(f'margin must be in [0, 0.2] m, got {value}')
        return float(value)

    def _data(self, margin: float | None, tool_contact: bool, moving: str | None = None
              ) -> pin.GeometryData:
        """The GeometryData set up for a margin, a contact mode and the pairs that can change
        when ``moving`` moves alone (None: all pairs), cached with its broad-phase manager."""
        m = self._margin if margin is None else self._check_margin(margin)
        if moving is not None and moving not in ARMS:
            raise ValueError(f'moving must be None or one of {ARMS}, got {moving!r}')
        key = (m, bool(tool_contact), moving)
        gd = self._datas.get(key)
        if gd is None:
            gd = pin.GeometryData(self.geom)
            for k in range(len(self._pairs)):
                req = gd.collisionRequests[k]
                req.num_max_contacts = 1
                req.security_margin = m
            for k in self._contact_idx:
                gd.collisionRequests[k].security_margin = 0.0
                if tool_contact:
                    gd.deactivateCollisionPair(k)
            if tool_contact:
                for k in self._no_margin_idx:
                    gd.collisionRequests[k].security_margin = 0.0
            if moving is not None:
                for k in self._static_idx[moving]:
                    gd.deactivateCollisionPair(k)
            self._datas[key] = gd
            # broad phase (AABB tree) over the same pairs, activations and margins: the fast
            # path of is_valid (checked against the pairwise loop in test_collision.py)
            self._managers[key] = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(
                self.model, self.geom, gd)
        return gd

    @property
    def T_flange_part(self) -> NDArray[np.float64]:
        """(4, 4) the grasp: part frame in the holder's link_7 frame."""
        return self._T_flange_part.copy()

    def set_grasp(self, T_flange_part: ArrayLike) -> None:
        """Move the part in the holder's link_7 frame (e.g. the grasp observed by ICP)."""
        T = np.asarray(T_flange_part, float).reshape(4, 4)
        self._T_flange_part = T.copy()
        obj = self.geom.geometryObjects[self._id['part']]
        obj.placement = self.joint_flange['holder'] * pin.SE3(T)
        V = self.vertices @ T[:3, :3].T + T[:3, 3]
        #: m, radius of the part about the holder's flange origin
        self.part_radius = float(np.linalg.norm(V, axis=1).max())

    # ------------------------------------------------------------------ checks
    def _config(self, q_holder: ArrayLike, q_cleaner: ArrayLike) -> NDArray[np.float64]:
        q = self._q
        q[:7] = q_holder
        q[7:] = q_cleaner
        return q

    def is_valid(self, q_holder: ArrayLike, q_cleaner: ArrayLike, tool_contact: bool = False,
                 margin: float | None = None, moving: str | None = None) -> bool:
        """True if nothing collides (stops at the first hit). q_*: (7,) rad; ``tool_contact``:
        the tool tip may touch the part; ``margin`` (m): default :attr:`margin`; ``moving``:
        'holder' | 'cleaner' checks only the pairs that involve that arm (with its tool or
        part), for a motion of that arm alone whose other pairs were checked once."""
        key = (self._margin if margin is None else margin, bool(tool_contact), moving)
        manager = self._managers.get(key)
        if manager is None:
            self._data(*key)
            manager = self._managers[key]
        return not pin.computeCollisions(self.model, self.data, manager,
                                         self._config(q_holder, q_cleaner), True)

    def is_valid_pairwise(self, q_holder: ArrayLike, q_cleaner: ArrayLike,
                          tool_contact: bool = False, margin: float | None = None,
                          moving: str | None = None) -> bool:
        """:meth:`is_valid` without the broad phase: every pair through coal (a reference)."""
        return not pin.computeCollisions(self.model, self.data, self.geom,
                                         self._data(margin, tool_contact, moving),
                                         self._config(q_holder, q_cleaner), True)

    def collisions(self, q_holder: ArrayLike, q_cleaner: ArrayLike, tool_contact: bool = False,
                   margin: float | None = None, moving: str | None = None) -> list[str]:
        """Names of the colliding pairs ('cleaner link_5 / part', 'tool shank / part', ...);
        empty: clear. Arguments as :meth:`is_valid`."""
        gd = self._data(margin, tool_contact, moving)
        pin.computeCollisions(self.model, self.data, self.geom, gd,
                              self._config(q_holder, q_cleaner), False)
        out = []
        results = gd.collisionResults
        active = gd.activeCollisionPairs
        for k, (i, j) in enumerate(self._pairs):
            if active[k] and results[k].isCollision():
                out.append(f'{self.names[i]} / {self.names[j]}')
        return out

    def clearance(self, q_holder: ArrayLike, q_cleaner: ArrayLike) -> float:
        """Minimum distance (m) between the cleaner with its tool (tip excluded) and the holder
        with the part and the table; <= 0 when they touch."""
        q = self._config(q_holder, q_cleaner)
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data, q)
        # bounding spheres order the pairs and skip those that cannot beat the best so far
        oMg = self.geom_data.oMg
        centres = np.array([oMg[g].act(c) for g, c in enumerate(self._sphere_centre)])
        i, j = self._distance_ij
        bound = (np.linalg.norm(centres[i] - centres[j], axis=1)
                 - self._sphere_radius[i] - self._sphere_radius[j])
        best = math.inf
        for n in np.argsort(bound):
            if bound[n] >= best:
                break
            k = self._distance_pairs[n]
            best = min(best, pin.computeDistance(self.geom, self.geom_data, k).min_distance)
        return float(best)

    # ------------------------------------------------------------------ paths
    def tcp_world(self, arm: str, q: ArrayLike) -> NDArray[np.float64]:
        """(4, 4) world pose of an arm's TCP (cleaner: tool face; holder: flange)."""
        qq = self._q.copy()
        qq[self._slice(arm)] = q
        pin.forwardKinematics(self.model, self.data, qq)
        return (self.data.oMi[self.flange_joint[arm]] * self.joint_flange[arm]
                * self.flange_tcp[arm]).homogeneous

    @staticmethod
    def _slice(arm: str) -> slice:
        if arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {arm!r}")
        return slice(0, 7) if arm == 'holder' else slice(7, 14)

    def tracked_points(self, arm: str, q: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """Tracked points (8, 3) (joint origins 1..7 and the TCP) and the flange rotation."""
        qq = self._q.copy()
        qq[self._slice(arm)] = q
        pin.forwardKinematics(self.model, self.data, qq)
        oMi = self.data.oMi
        pts = [oMi[j].translation for j in self.arm_joints[arm]]
        flange = oMi[self.flange_joint[arm]] * self.joint_flange[arm]
        pts.append((flange * self.flange_tcp[arm]).translation)
        return np.array(pts), flange.rotation.copy()

    def displacement(self, arm: str, a: tuple, b: tuple) -> float:
        """Bound (m) on how far any tracked point, the tool rim or the part moves a -> b."""
        pa, Ra = a
        pb, Rb = b
        d = float(np.linalg.norm(pa - pb, axis=1).max())
        angle = float(np.linalg.norm(pin.log3(Ra.T @ Rb)))
        extent = self.part_radius if arm == 'holder' else self.tool_radius
        ref = np.linalg.norm(pa[-1] - pb[-1]) if arm == 'cleaner' else np.linalg.norm(
            pa[-2] - pb[-2])  # TCP (tool rim about it) / flange (part about it)
        return max(d, float(ref) + extent * angle)

    def sample_path(self, arm: str, Q: ArrayLike, max_step: float = 0.01
                    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """Samples of the linear interpolation of the joint path Q (K, 7) rad such that no
        tracked point moves more than ``max_step`` m between consecutive samples (the arm's
        joint origins and TCP; the tool rim (cleaner) or the part's bounding sphere (holder)).

        Returns:
            samples (S, 7), segment (S,) index i of the waypoint each sample starts from
            (sample on [Q[i], Q[i+1])), travel (S,) m cumulative displacement bound from Q[0]
            (the sum of :meth:`displacement` over the samples: >= the TCP's path length).
        """
        Q = np.asarray(Q, float).reshape(-1, 7)
        if max_step <= 0:
            raise ValueError(f'max_step must be > 0, got {max_step}')
        out, seg, travel = [Q[0]], [0], [0.0]
        prev = self.tracked_points(arm, Q[0])
        for i in range(len(Q) - 1):
            n = max(1, math.ceil(self.displacement(arm, prev, self.tracked_points(arm, Q[i + 1]))
                                 / max_step))
            while True:
                s = np.linspace(0.0, 1.0, n + 1)[1:]
                qs = Q[i] + s[:, None] * (Q[i + 1] - Q[i])
                pts = [self.tracked_points(arm, q) for q in qs]
                steps = [self.displacement(arm, x, y) for x, y in zip([prev, *pts[:-1]], pts,
                                                                         strict=True)]
                if max(steps) <= max_step or n > 100_000:
                    break
                n = max(n * 2, math.ceil(n * max(steps) / max_step))
            prev = pts[-1]
            out.extend(qs)
            seg.extend([i] * (n - 1) + [i + 1])
            travel.extend(travel[-1] + np.cumsum(steps))
        return np.array(out), np.array(seg, np.int64), np.array(travel)

    def path_valid(self, arm: str, Q: ArrayLike, q_other: ArrayLike, max_step: float = 0.01,
                   tool_contact_first: float = 0.0, margin: float | None = None
                   ) -> tuple[bool, int, str]:
        """Check the linear interpolation of a joint path of one arm, the other one still.

        Args:
            arm: 'holder' or 'cleaner', the moving arm.
            Q: (K, 7) rad, waypoints.
            q_other: (7,) rad, the other arm.
            max_step: m, no tracked point moves more than this between checked samples.
            tool_contact_first: m; while the moving arm's tracked points have travelled at most
                this far from Q[0], the tool face may touch the part (an escape out of contact)
                and no margin applies.
            margin: m, security margin elsewhere (default :attr:`margin`) of the pairs that
                involve the moving arm; the others are checked once, at the start, without.

        Returns:
            (ok, index, reason): index of the waypoint the first bad sample starts from
            (-1 if ok), reason names the sample and the colliding pair ('' if ok).
        """
        Q = np.asarray(Q, float).reshape(-1, 7)
        q_other = np.asarray(q_other, float).reshape(7)
        lo, hi = self.lower[arm], self.upper[arm]
        for k, q in enumerate(Q):
            if np.any(q < lo - 1e-9) or np.any(q > hi + 1e-9):
                j = int(np.argmax((q < lo - 1e-9) | (q > hi + 1e-9)))
                return False, k, f'waypoint {k}: {arm} joint {j + 1} at {q[j]:.3f} rad outside ' \
                                 f'[{lo[j]:.3f}, {hi[j]:.3f}]'
        samples, seg, travel = self.sample_path(arm, Q, max_step)
        # the pairs the motion cannot change, once, without margin
        pair = (q_other, Q[0]) if arm == 'cleaner' else (Q[0], q_other)
        contact = tool_contact_first > 0
        if not self.is_valid(*pair, tool_contact=contact, margin=0.0):
            return False, 0, (f'{arm} path at its start: '
                              + ', '.join(self.collisions(*pair, tool_contact=contact,
                                                          margin=0.0)))
        for q, i, s in zip(samples, seg, travel, strict=True):
            contact = s < tool_contact_first
            pair = (q_other, q) if arm == 'cleaner' else (q, q_other)
            m = 0.0 if contact else margin
            if not self.is_valid(*pair, tool_contact=contact, margin=m, moving=arm):
                hits = self.collisions(*pair, tool_contact=contact, margin=m, moving=arm)
                return False, int(i), (f'{arm} path after waypoint {i} ({s:.3f} m along): '
                                       + ', '.join(hits))
        return True, -1, ''

