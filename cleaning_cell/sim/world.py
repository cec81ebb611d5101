"""The PyBullet cell: a table, two LBR iiwa at their config base poses, the part held at the
holding arm's flange by the config grasp, the cylindrical tool on the cleaning arm's flange."""
from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.transforms import invert, to_quat
from cleaning_cell.sim.stain_texture import StainTexture

ARMS = ('holder', 'cleaner')
URDF_JOINTS = tuple(f'lbr_iiwa_joint_{i}' for i in range(1, 8))
TOOL_SIDE = 'tool side touches part behind the tool face'   # a contacts() key


def describe(desc: str, dist: float, face_band: float) -> str:
    """The message of one contacts() entry (the tool-side contact names its depth)."""
    if desc == TOOL_SIDE:
        return (f'tool side touches part {(face_band - dist) * 1000:.1f} mm behind the '
                f'tool face')
    return desc


def resolve_urdf(spec: str) -> str:
    """A URDF path from a cell.yaml spec: ``pybullet_data:<rel>``, ``package:<rel>`` or a path."""
    if spec.startswith('pybullet_data:'):
        import pybullet_data  # noqa: PLC0415

        return os.path.join(pybullet_data.getDataPath(), spec.split(':', 1)[1])
    if spec.startswith('package:'):
        return str(Path(__file__).resolve().parents[1] / spec.split(':', 1)[1])
    return spec


@dataclass
class Arm:
    """One iiwa in the sim. Angles rad, velocities rad/s, all arrays (7,)."""

    name: str
    body: int
    urdf: str
    joints: list[int]            # PyBullet joint indices of joints 1..7
    flange: int                  # PyBullet link index of the flange link
    T_world_base: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    velocity: NDArray[np.float64]
    home: NDArray[np.float64]
    joint_names: list[str]       # ROS names: <prefix>1..7


@dataclass(frozen=True)
class ToolGeometry:
    """Tool cylinder on the cleaner's flange: radius/length (m); TCP at its face, z out."""

    radius: float
    length: float
    flange_offset: float

    @property
    def T_flange_tcp(self) -> NDArray[np.float64]:
        """(4, 4) TCP in the flange frame."""
        T = np.eye(4)
        T[2, 3] = self.flange_offset + self.length
        return T

    @property
    def T_flange_body(self) -> NDArray[np.float64]:
        """(4, 4) cylinder centre in the flange frame."""
        T = np.eye(4)
        T[2, 3] = self.flange_offset + self.length / 2
        return T


@dataclass(frozen=True)
class ArmSpec:
    """One arm of the cell as the sim builds it (cell.yaml ``robots.<arm>``; ``source`` names
    that section in errors): URDF path, (4, 4) base pose, flange link, joint speed limits (7,)
    deg/s, home (7,) rad, the ROS joint names' prefix."""

    urdf: str
    T_world_base: NDArray[np.float64]
    flange_link: str
    velocity_limits_deg_s: tuple[float, ...]
    home: tuple[float, ...]
    joint_prefix: str
    source: str = ''


@dataclass(frozen=True)
class WorldSpec:
    """What the sim's world is built of (cell.yaml and sim.yaml: ``settings.sim``): the physics
    step (s), the table (size (3,) m, RGBA), the arms, the tool (and its RGBA), the grasp
    (4, 4) T_flange_part, the part's paint (clean colour, darkening per layer, layer thickness
    m) and its collision mesh's triangle budget."""

    dt: float
    table_size: tuple[float, float, float]
    table_color: tuple[float, ...]
    arms: dict[str, ArmSpec]
    tool: ToolGeometry
    tool_color: tuple[float, ...]
    T_flange_part: NDArray[np.float64]
    clean_color: tuple[float, float, float]
    layer_darkening: tuple[float, float, float]
    layer_thickness: float
    collision_triangles: int = 1500


class SimWorld:
    """Bodies and poses of the cell in one PyBullet DIRECT client (metres, radians).

    Args:
        spec: the cell's bodies, poses and colours (:class:`WorldSpec`).
        vertices: (V, 3) part mesh in the part frame, metres.
        faces: (F, 3) triangle vertex indices (triangle index = patch id).
        thickness: (F,) initial stain thickness per triangle, metres.
    """

    def __init__(self, spec: WorldSpec, vertices: ArrayLike, faces: ArrayLike,
                 thickness: ArrayLike):
        self.vertices = np.array(vertices, float)
        self.faces = np.array(faces, np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f'vertices: expected (V, 3), got {self.vertices.shape}')
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f'faces: expected (F, 3), got {self.faces.shape}')
        self.spec = spec
        self._local: dict | None = None
        self.workdir = Path(tempfile.mkdtemp(prefix='cleaning_cell_sim_'))
        self.client = p.connect(p.DIRECT)
        try:
            self._build(thickness)
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------------ building
    def _build(self, thickness: ArrayLike) -> None:
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, 0, physicsClientId=c)  # the iiwa compensates gravity
        p.setTimeStep(self.spec.dt, physicsClientId=c)
        size = list(self.spec.table_size)
        self.table_size = size
        half = [size[0] / 2, size[1] / 2, size[2] / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c,
                                  rgbaColor=list(self.spec.table_color))
        self.table = p.createMultiBody(0, col, vis, [0, 0, -half[2]], physicsClientId=c)
        self.arms = {name: self._load_arm(name) for name in ARMS}
        self.tool = self._load_tool()
        self.T_flange_part = np.array(self.spec.T_flange_part, float)
        self.texture = StainTexture(
            len(self.faces), list(self.spec.clean_color), list(self.spec.layer_darkening),
            self.spec.layer_thickness)
        obj = self.texture.write_obj(self.workdir / 'part.obj', self.vertices, self.faces)
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), physicsClientId=c)
        col_obj = self._collision_mesh(self.workdir / 'part_collision.obj')
        col = p.createCollisionShape(p.GEOM_MESH, fileName=str(col_obj), physicsClientId=c,
                                     flags=p.GEOM_FORCE_CONCAVE_TRIMESH)
        if vis < 0 or col < 0:
            raise RuntimeError(f'PyBullet could not build the part mesh from {obj}')
        self.part = p.createMultiBody(0, col, vis, physicsClientId=c)
        from scipy.spatial import ConvexHull, cKDTree  # noqa: PLC0415

        self._part_tree = cKDTree(self.vertices)
        self._hull_vertices = self.vertices[ConvexHull(self.vertices).vertices]
        self.texture.attach(c, self.part, self.workdir, thickness)
        # PyBullet generates no contacts while stepping (so a step costs microseconds);
        # collisions are queried explicitly in collisions(). Touching by design, not collisions:
        # the grasped part and the holder's wrist, the tool and the cleaner's wrist, the arm
        # bases and the table.
        holder, cleaner = self.arms['holder'], self.arms['cleaner']
        for body in (self.table, self.part, self.tool, holder.body, cleaner.body):
            for link in range(-1, p.getNumJoints(body, physicsClientId=c)):
                p.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=c)
        self._allowed = {(self.part, -1, holder.body, holder.flange - 1),
                         (self.part, -1, holder.body, holder.flange),
                         (self.tool, -1, cleaner.body, cleaner.flange - 1),
                         (self.tool, -1, cleaner.body, cleaner.flange)}
        for arm in (holder, cleaner):
            self._allowed |= {(self.table, -1, arm.body, -1),
                              (self.table, -1, arm.body, arm.joints[0])}
        self._pairs = [(holder.body, cleaner.body), (self.table, holder.body),
                       (self.table, cleaner.body), (self.part, cleaner.body),
                       (self.part, holder.body), (self.tool, holder.body),
                       (self.tool, cleaner.body)]
        for arm in self.arms.values():
            self.set_joints(arm.name, arm.home)
        self.sync_attached()

    def _collision_mesh(self, path: Path) -> Path:
        """The part decimated for PyBullet's arm-part collision checks (OBJ at ``path``); the
        tool-part contact uses the full mesh."""
        import open3d as o3d  # noqa: PLC0415

        n = self.spec.collision_triangles
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.faces))
        if len(self.faces) > n:
            mesh = mesh.simplify_quadric_decimation(n)
        V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        lines = [f'v {x:.9g} {y:.9g} {z:.9g}' for x, y, z in V]
        lines += [f'f {a + 1} {b + 1} {c + 1}' for a, b, c in F]
        path.write_text('\n'.join(lines) + '\n')
        return path

    def _load_arm(self, name: str) -> Arm:
        r = self.spec.arms[name]
        urdf = r.urdf
        if not os.path.isfile(urdf):
            raise ValueError(f'{r.source}: field urdf: file not found: {urdf}')
        T = np.asarray(r.T_world_base, float)
        pos, quat = to_quat(T)
        body = p.loadURDF(urdf, pos.tolist(), quat.tolist(), useFixedBase=True,
                          physicsClientId=self.client)
        by_name = {}
        links = {}
        for j in range(p.getNumJoints(body, physicsClientId=self.client)):
            info = p.getJointInfo(body, j, physicsClientId=self.client)
            by_name[info[1].decode()] = (j, info[8], info[9], info[11])
            links[info[12].decode()] = j
        missing = [n for n in URDF_JOINTS if n not in by_name]
        if missing:
            raise ValueError(f'{r.source}: {urdf} lacks joints {missing}')
        flange_name = r.flange_link
        if flange_name not in links:
            raise ValueError(f'{r.source}: field flange_link: no link {flange_name!r} in {urdf}')
        joints = [by_name[n][0] for n in URDF_JOINTS]
        lower = np.array([by_name[n][1] for n in URDF_JOINTS])
        upper = np.array([by_name[n][2] for n in URDF_JOINTS])
        vel_deg = list(r.velocity_limits_deg_s)
        velocity = np.radians(vel_deg)
        if (velocity <= 0).any():
            raise ValueError(f'velocity limits must be > 0, got {vel_deg}')
        home = np.array(r.home, float)
        if ((home < lower) | (home > upper)).any():
            raise ValueError(f'{r.source}: field home: {home.tolist()} outside joint limits')
        prefix = r.joint_prefix
        return Arm(name, body, urdf, joints, links[flange_name], T, lower, upper, velocity, home,
                   [f'{prefix}{i}' for i in range(1, 8)])

    def _load_tool(self) -> int:
        self.tool_geometry = self.spec.tool
        g = self.tool_geometry
        c = self.client
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=g.radius, height=g.length,
                                     physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=g.radius, length=g.length,
                                  rgbaColor=list(self.spec.tool_color),
                                  physicsClientId=c)
        return p.createMultiBody(0, col, vis, physicsClientId=c)

    # ------------------------------------------------------------------ state
    def set_joints(self, arm: str, q: ArrayLike) -> None:
        """Teleport an arm to joint angles q (7,) rad, zero velocity (no motion checks)."""
        a = self.arms[arm]
        for j, v in zip(a.joints, np.asarray(q, float), strict=True):
            p.resetJointState(a.body, j, float(v), 0.0, physicsClientId=self.client)

    def command_joints(self, arm: str, q: ArrayLike, qd: ArrayLike, gain: float) -> None:
        """Joint-motor setpoints: positions q (7,) rad, velocities qd (7,) rad/s."""
        a = self.arms[arm]
        p.setJointMotorControlArray(
            a.body, a.joints, p.POSITION_CONTROL, targetPositions=list(map(float, q)),
            targetVelocities=list(map(float, qd)), forces=[300.0] * 7,
            positionGains=[gain] * 7, velocityGains=[1.0] * 7, physicsClientId=self.client)

    def step(self) -> None:
        """One physics step (joint motors act); attached bodies follow their flanges."""
        p.stepSimulation(physicsClientId=self.client)
        self.sync_attached()

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        a = self.arms[arm]
        states = p.getJointStates(a.body, a.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def joint_velocities(self, arm: str) -> NDArray[np.float64]:
        a = self.arms[arm]
        states = p.getJointStates(a.body, a.joints, physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def flange_pose(self, arm: str) -> NDArray[np.float64]:
        """(4, 4) T_world_flange of an arm's flange link (URDF link frame)."""
        a = self.arms[arm]
        s = p.getLinkState(a.body, a.flange, computeForwardKinematics=1,
                           physicsClientId=self.client)
        T = np.eye(4)
        T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(s[5]), (3, 3))
        T[:3, 3] = s[4]
        return T

    def tcp_pose(self) -> NDArray[np.float64]:
        """(4, 4) T_world_tcp of the cleaning tool's face centre, z out of the tool."""
        return self.flange_pose('cleaner') @ self.tool_geometry.T_flange_tcp

    def part_pose(self) -> NDArray[np.float64]:
        """(4, 4) true T_world_part: the holder's flange times the grasp."""
        return self.flange_pose('holder') @ self.T_flange_part

    def sync_attached(self) -> None:
        """Place the part and the tool rigidly on their flanges."""
        c = self.client
        if self._local is None:
            self._local = {
                'holder': (self.part, *map(list, to_quat(self.T_flange_part))),
                'cleaner': (self.tool, *map(list, to_quat(self.tool_geometry.T_flange_body)))}
        for arm, (body, lp, lq) in self._local.items():
            a = self.arms[arm]
            s = p.getLinkState(a.body, a.flange, computeForwardKinematics=1, physicsClientId=c)
            pos, quat = p.multiplyTransforms(s[4], s[5], lp, lq, physicsClientId=c)
            p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=c)

    def body_name(self, body: int, link: int = -1) -> str:
        """Human name of a body (and link) for messages."""
        for a in self.arms.values():
            if body == a.body:
                if link < 0:
                    return f'{a.name} arm base'
                name = p.getJointInfo(body, link, physicsClientId=self.client)[12].decode()
                return f'{a.name} arm {name}'
        return {self.table: 'table', self.part: 'part', self.tool: 'tool'}.get(body,
                                                                            f'body {body}')

    def collisions(self, tool_face_allowed: bool, face_band: float,
                   moving: str | None = None) -> list[str]:
        """Descriptions of the collisions now: arm-arm, arm-table, arm-part, tool-arm (PyBullet
        contacts, the part decimated), part-table, tool-table and tool-part (full mesh; outside
        the tool face when ``tool_face_allowed``, else any contact). ``moving``: only the
        pairs that can change when that arm alone moves."""
        return [describe(desc, dist, face_band)
                for desc, dist in self.contacts(tool_face_allowed, face_band, moving).items()]

    def contacts(self, tool_face_allowed: bool, face_band: float,
                 moving: str | None = None) -> dict[str, float]:
        """The collisions of :meth:`collisions` with their signed distance (m, <= 0; more
        negative = deeper): PyBullet's closest-point distance of the pair, the depth of the part
        hull or the tool rim below the table top, the depth of the deepest part vertex inside
        the tool cylinder (behind the tool face band when ``tool_face_allowed``)."""
        c = self.client
        out: dict[str, float] = {}

        def add(desc: str, dist: float) -> None:
            out[desc] = min(out.get(desc, 0.0), float(dist))

        if moving == 'cleaner':
            cleaner = self.arms['cleaner'].body
            pairs = [ab for ab in self._pairs if cleaner in ab or self.tool in ab]
        else:
            pairs = self._pairs
        for a, b in pairs:
            for pt in p.getClosestPoints(a, b, 0.0, physicsClientId=c):
                if pt[8] > 0.0 or (a, pt[3], b, pt[4]) in self._allowed:
                    continue
                add(f'{self.body_name(a, pt[3])} touches {self.body_name(b, pt[4])}', pt[8])
        T_part = self.part_pose()
        if moving != 'cleaner':
            hull = self._hull_vertices @ T_part[:3, :3].T + T_part[:3, 3]
            under = self._over_table(hull)
            if under.any():
                add('part touches table', hull[under, 2].min())
        g = self.tool_geometry
        T_body = self.flange_pose('cleaner') @ g.T_flange_body
        axis, centre = T_body[:3, 2], T_body[:3, 3]
        ends = np.array([centre - axis * g.length / 2, centre + axis * g.length / 2])
        rim = ends.copy()
        rim[:, 2] -= g.radius * math.sqrt(max(0.0, 1.0 - axis[2] ** 2))
        under = self._over_table(rim)
        if under.any():
            add('tool touches table', rim[under, 2].min())
        # tool-part: full-mesh vertices inside the tool cylinder (tool frame: z from -L to 0)
        T_tcp_part = invert(T_part) @ self.tcp_pose()
        centre_part = T_tcp_part[:3, 3] - T_tcp_part[:3, 2] * g.length / 2
        ids = self._part_tree.query_ball_point(centre_part, math.hypot(g.length / 2, g.radius))
        if ids:
            d = self.vertices[ids] - T_tcp_part[:3, 3]
            z = d @ T_tcp_part[:3, 2]
            r = np.linalg.norm(d - z[:, None] * T_tcp_part[:3, 2], axis=1)
            inside = (z <= 0.0) & (z >= -g.length) & (r <= g.radius)
            if inside.any():
                deepest = float(-z[inside].min())
                if not tool_face_allowed:
                    add('tool touches part outside a contact path', -deepest)
                elif deepest > face_band:
                    add(TOOL_SIDE, face_band - deepest)
        return out

    def _over_table(self, points: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which world points (N, 3) are inside the table slab (top face z = 0)."""
        size = self.table_size
        return ((points[:, 2] <= 0.0) & (points[:, 2] >= -size[2])
                & (np.abs(points[:, 0]) <= size[0] / 2) & (np.abs(points[:, 1]) <= size[1] / 2))

    def close(self) -> None:
        try:
            if p.isConnected(self.client):
                p.disconnect(self.client)
        finally:
            shutil.rmtree(self.workdir, ignore_errors=True)
