"""numpy <-> ROS 2 messages: the only place in the package where message conversion lives.

Clouds: PointCloud2 with named, typed fields, both directions, any field set (``fields`` dicts
map a field name to an (N,) or organised (H, W) array; dtypes int8..float64 map to the
PointField datatypes). Images: rgb8/bgr8 and 32FC1/16UC1 depth. Poses as 4x4 matrices
(metres). Paths carry timed poses: pose k's ``header.stamp`` is the path's ``header.stamp`` plus
``times[k]`` seconds. Joint trajectories and states as name lists + (K, n) arrays.
Meshes as (V, 3) vertices + (F, 3) faces. Diagnostics as name/level/message + a values dict.

Every function validates shapes and raises ``ValueError`` naming the argument and the shape.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseArray,
    PoseStamped,
    Quaternion,
    Vector3,
    WrenchStamped,
)
from nav_msgs.msg import Path
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from shape_msgs.msg import Mesh, MeshTriangle
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from cleaning_cell.core.geometry.transforms import from_quat, to_quat

# --------------------------------------------------------------------------- time and headers

def stamp_from_seconds(t: float) -> Time:
    """builtin_interfaces/Time from seconds (float, >= 0)."""
    if not math.isfinite(t) or t < 0:
        raise ValueError(f'stamp: seconds must be finite and >= 0, got {t!r}')
    sec = int(math.floor(t))
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return Time(sec=sec, nanosec=nsec)


def seconds_from_stamp(stamp: Time) -> float:
    """Seconds (float) from a builtin_interfaces/Time."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_id(stamp: Time) -> str:
    """A command id from a header stamp: ``'<sec>.<nanosec, 9 digits>'``."""
    return f'{stamp.sec}.{stamp.nanosec:09d}'


def header(frame_id: str = '', stamp: Time | None = None) -> Header:
    return Header(frame_id=frame_id, stamp=stamp if stamp is not None else Time())


def _duration(t: float) -> Duration:
    s = stamp_from_seconds(t)
    return Duration(sec=s.sec, nanosec=s.nanosec)


# --------------------------------------------------------------------------- point clouds

_DTYPE_TO_FIELD = {
    np.dtype(np.int8): PointField.INT8, np.dtype(np.uint8): PointField.UINT8,
    np.dtype(np.int16): PointField.INT16, np.dtype(np.uint16): PointField.UINT16,
    np.dtype(np.int32): PointField.INT32, np.dtype(np.uint32): PointField.UINT32,
    np.dtype(np.float32): PointField.FLOAT32, np.dtype(np.float64): PointField.FLOAT64,
}
_FIELD_TO_DTYPE = {v: k for k, v in _DTYPE_TO_FIELD.items()}


def pointcloud2_from_fields(fields: Mapping[str, np.ndarray], frame_id: str = '',
                            stamp: Time | None = None) -> PointCloud2:
    """PointCloud2 from named arrays, all of one shape: (N,) unorganised or (H, W) organised.

    Each array keeps its dtype (bool is stored as uint8; int64/uint64 are refused: PointField has
    no 64-bit integers). Fields are packed in the given order with no padding.
    """
    if not fields:
        raise ValueError('pointcloud2_from_fields: no fields given')
    arrays = {}
    shape = None
    for name, arr in fields.items():
        arr = np.asarray(arr)
        if arr.dtype == bool:
            arr = arr.astype(np.uint8)
        if arr.dtype not in _DTYPE_TO_FIELD:
            raise ValueError(f'pointcloud2_from_fields: field {name!r} has dtype {arr.dtype}; '
                             f'use one of int8..uint32, float32, float64')
        if arr.ndim not in (1, 2):
            raise ValueError(f'pointcloud2_from_fields: field {name!r} has shape {arr.shape}; '
                             f'expected (N,) or (H, W)')
        if shape is None:
            shape = arr.shape
        elif arr.shape != shape:
            raise ValueError(f'pointcloud2_from_fields: field {name!r} has shape {arr.shape}, '
                             f'the others {shape}')
        arrays[name] = arr
    height, width = (1, shape[0]) if len(shape) == 1 else shape
    dtype = np.dtype([(n, a.dtype.newbyteorder('<')) for n, a in arrays.items()])
    packed = np.empty(height * width, dtype=dtype)
    for n, a in arrays.items():
        packed[n] = a.reshape(-1)
    msg = PointCloud2()
    msg.header = header(frame_id, stamp)
    msg.height, msg.width = int(height), int(width)
    msg.fields = [PointField(name=n, offset=int(dtype.fields[n][1]),
                             datatype=_DTYPE_TO_FIELD[arrays[n].dtype], count=1)
                  for n in arrays]
    msg.is_bigendian = False
    msg.point_step = dtype.itemsize
    msg.row_step = dtype.itemsize * int(width)
    msg.is_dense = not any(np.issubdtype(a.dtype, np.floating) and np.isnan(a).any()
                           for a in arrays.values())
    msg.data = packed.tobytes()
    return msg


def fields_from_pointcloud2(msg: PointCloud2, names: Sequence[str] | None = None
                            ) -> dict[str, np.ndarray]:
    """Named arrays from a PointCloud2: (N,) if height == 1, else (H, W). Any offsets/endianness.

    Args:
        names: the fields to return (default all); a missing name raises ValueError.
    """
    order = '>' if msg.is_bigendian else '<'
    available = {f.name: f for f in msg.fields}
    wanted = list(names) if names is not None else list(available)
    for n in wanted:
        if n not in available:
            raise ValueError(f'PointCloud2 has no field {n!r} (fields: {sorted(available)})')
    spec = {'names': [], 'formats': [], 'offsets': [], 'itemsize': msg.point_step}
    for n in wanted:
        f = available[n]
        if f.datatype not in _FIELD_TO_DTYPE:
            raise ValueError(f'PointCloud2 field {n!r} has unknown datatype {f.datatype}')
        base = _FIELD_TO_DTYPE[f.datatype].newbyteorder(order)
        spec['names'].append(n)
        spec['formats'].append(base if f.count <= 1 else (base, (f.count,)))
        spec['offsets'].append(f.offset)
    n_points = msg.height * msg.width
    expected = msg.row_step * msg.height
    if len(msg.data) < expected or msg.row_step < msg.point_step * msg.width:
        raise ValueError(f'PointCloud2 data has {len(msg.data)} bytes; {msg.height}x{msg.width} '
                         f'points at row_step {msg.row_step} need {expected}')
    buf = np.frombuffer(msg.data, dtype=np.uint8, count=expected)
    rows = buf.reshape(msg.height, msg.row_step)[:, :msg.point_step * msg.width]
    structured = np.ascontiguousarray(rows).view(np.dtype(spec)).reshape(-1)
    out = {}
    for n in wanted:
        arr = structured[n].astype(structured[n].dtype.newbyteorder('='))
        if msg.height > 1:
            arr = arr.reshape((msg.height, msg.width) + arr.shape[1:])
        out[n] = arr
    assert n_points == structured.shape[0]
    return out


def pointcloud2_from_xyz(points: np.ndarray, frame_id: str = '',
                         stamp: Time | None = None) -> PointCloud2:
    """x, y, z float32 cloud from (N, 3) or organised (H, W, 3) points (NaN = no return)."""
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f'points: expected (N, 3) or (H, W, 3), got {pts.shape}')
    return pointcloud2_from_fields({'x': pts[..., 0], 'y': pts[..., 1], 'z': pts[..., 2]},
                                   frame_id, stamp)


def xyz_from_pointcloud2(msg: PointCloud2) -> np.ndarray:
    """(N, 3) float32 points, or (H, W, 3) for an organised cloud."""
    f = fields_from_pointcloud2(msg, ['x', 'y', 'z'])
    return np.stack([f['x'], f['y'], f['z']], axis=-1).astype(np.float32, copy=False)


# --------------------------------------------------------------------------- images

def image_from_rgb(rgb: np.ndarray, frame_id: str = '', stamp: Time | None = None) -> Image:
    """sensor_msgs/Image rgb8 from an (H, W, 3) uint8 array."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f'rgb: expected (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}')
    return Image(header=header(frame_id, stamp), height=rgb.shape[0], width=rgb.shape[1],
                 encoding='rgb8', is_bigendian=0, step=rgb.shape[1] * 3,
                 data=np.ascontiguousarray(rgb).tobytes())


def rgb_from_image(msg: Image) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an rgb8, bgr8, rgba8 or bgra8 Image (row padding allowed)."""
    channels = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4}
    if msg.encoding not in channels:
        raise ValueError(f'Image encoding {msg.encoding!r} is not a colour encoding '
                         f'({sorted(channels)})')
    c = channels[msg.encoding]
    img = _image_rows(msg, np.dtype(np.uint8), c)
    if msg.encoding.startswith('bgr'):
        img = img[..., [2, 1, 0]]
    return np.ascontiguousarray(img[..., :3])


def image_from_depth(depth: np.ndarray, frame_id: str = '', stamp: Time | None = None) -> Image:
    """32FC1 Image (metres, NaN = no return) from an (H, W) array."""
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f'depth: expected (H, W), got {d.shape}')
    return Image(header=header(frame_id, stamp), height=d.shape[0], width=d.shape[1],
                 encoding='32FC1', is_bigendian=int(sys.byteorder == 'big'),
                 step=d.shape[1] * 4, data=np.ascontiguousarray(d).tobytes())


def depth_from_image(msg: Image) -> np.ndarray:
    """(H, W) float32 metres from a 32FC1 (metres) or 16UC1 (millimetres, 0 = none) Image."""
    if msg.encoding == '32FC1':
        dt = np.dtype(np.float32).newbyteorder('>' if msg.is_bigendian else '<')
        return _image_rows(msg, dt, 1)[..., 0].astype(np.float32)
    if msg.encoding == '16UC1':
        dt = np.dtype(np.uint16).newbyteorder('>' if msg.is_bigendian else '<')
        mm = _image_rows(msg, dt, 1)[..., 0].astype(np.float32)
        mm[mm == 0] = np.nan
        return mm / 1000.0
    raise ValueError(f'Image encoding {msg.encoding!r} is not a depth encoding (32FC1, 16UC1)')


def _image_rows(msg: Image, dtype: np.dtype, channels: int) -> np.ndarray:
    row_bytes = msg.width * channels * dtype.itemsize
    if msg.step < row_bytes or len(msg.data) < msg.step * msg.height:
        raise ValueError(f'Image {msg.width}x{msg.height} {msg.encoding}: step {msg.step} and '
                         f'{len(msg.data)} data bytes are too small')
    buf = np.frombuffer(msg.data, dtype=np.uint8, count=msg.step * msg.height)
    rows = buf.reshape(msg.height, msg.step)[:, :row_bytes]
    return np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width, channels)


def camera_info(width: int, height: int, K: np.ndarray, frame_id: str = '',
                stamp: Time | None = None, D: Sequence[float] = ()) -> CameraInfo:
    """CameraInfo for a pinhole camera with (3, 3) intrinsics K (pixels); plumb_bob model."""
    K = np.asarray(K, float)
    if K.shape != (3, 3):
        raise ValueError(f'K: expected (3, 3), got {K.shape}')
    P = np.zeros((3, 4))
    P[:, :3] = K
    msg = CameraInfo(header=header(frame_id, stamp), width=int(width), height=int(height),
                     distortion_model='plumb_bob')
    msg.k = K.reshape(-1).tolist()
    msg.d = [float(v) for v in D] or [0.0] * 5
    msg.r = np.eye(3).reshape(-1).tolist()
    msg.p = P.reshape(-1).tolist()
    return msg


def intrinsics_from_camera_info(msg: CameraInfo) -> tuple[np.ndarray, int, int]:
    """((3, 3) K, width, height) from a CameraInfo."""
    return np.asarray(msg.k, float).reshape(3, 3), int(msg.width), int(msg.height)


# --------------------------------------------------------------------------- poses

def _check_T(T: np.ndarray, name: str = 'T') -> np.ndarray:
    T = np.asarray(T, float)
    if T.shape != (4, 4):
        raise ValueError(f'{name}: expected a (4, 4) transform, got {T.shape}')
    if not np.isfinite(T).all():
        raise ValueError(f'{name}: transform has NaN or inf')
    return T


def pose_from_matrix(T: np.ndarray) -> Pose:
    """geometry_msgs/Pose from a (4, 4) transform."""
    t, q = to_quat(_check_T(T))
    return Pose(position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                       w=float(q[3])))


def matrix_from_pose(pose: Pose) -> np.ndarray:
    """(4, 4) transform from a geometry_msgs/Pose (the quaternion is normalised)."""
    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z,
                  pose.orientation.w])
    n = np.linalg.norm(q)
    if not np.isfinite(q).all() or n < 1e-9:
        raise ValueError(f'pose orientation is not a valid quaternion: {q.tolist()}')
    p = [pose.position.x, pose.position.y, pose.position.z]
    if not np.isfinite(p).all():
        raise ValueError(f'pose position has NaN or inf: {p}')
    return from_quat(p, q / n)


def pose_stamped_from_matrix(T: np.ndarray, frame_id: str = 'world',
                             stamp: Time | None = None) -> PoseStamped:
    return PoseStamped(header=header(frame_id, stamp), pose=pose_from_matrix(T))


def pose_array_from_matrices(Ts: Sequence[np.ndarray] | np.ndarray, frame_id: str = 'world',
                             stamp: Time | None = None) -> PoseArray:
    """PoseArray from K (4, 4) transforms."""
    return PoseArray(header=header(frame_id, stamp),
                     poses=[pose_from_matrix(T) for T in Ts])


def matrices_from_pose_array(msg: PoseArray) -> np.ndarray:
    """(K, 4, 4) transforms from a PoseArray."""
    return np.array([matrix_from_pose(p) for p in msg.poses]).reshape(-1, 4, 4)


def path_from_poses(times: np.ndarray, poses: np.ndarray, frame_id: str = 'world',
                    stamp: Time | None = None) -> Path:
    """nav_msgs/Path of timed poses: pose k stamped at ``stamp + times[k]`` (times (K,) s,
    non-decreasing, >= 0; poses (K, 4, 4))."""
    times = np.asarray(times, float)
    poses = np.asarray(poses, float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or times.shape != (poses.shape[0],):
        raise ValueError(f'path: expected times (K,) and poses (K, 4, 4), got {times.shape} '
                         f'and {poses.shape}')
    if (times < 0).any() or (np.diff(times) < 0).any() or not np.isfinite(times).all():
        raise ValueError('path: times must be finite, >= 0 and non-decreasing')
    stamp = stamp if stamp is not None else Time()
    t0 = seconds_from_stamp(stamp)
    msg = Path(header=header(frame_id, stamp))
    msg.poses = [pose_stamped_from_matrix(T, frame_id, stamp_from_seconds(t0 + t))
                 for t, T in zip(times, poses, strict=True)]
    return msg


def poses_from_path(msg: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times (K,) s relative to the path stamp, poses (K, 4, 4)) from a nav_msgs/Path."""
    t0 = seconds_from_stamp(msg.header.stamp)
    times = np.array([seconds_from_stamp(p.header.stamp) - t0 for p in msg.poses])
    poses = np.array([matrix_from_pose(p.pose) for p in msg.poses]).reshape(-1, 4, 4)
    return times, poses


def wrench_stamped(force: Sequence[float], torque: Sequence[float], frame_id: str = 'tool',
                   stamp: Time | None = None) -> WrenchStamped:
    msg = WrenchStamped(header=header(frame_id, stamp))
    msg.wrench.force = Vector3(x=float(force[0]), y=float(force[1]), z=float(force[2]))
    msg.wrench.torque = Vector3(x=float(torque[0]), y=float(torque[1]), z=float(torque[2]))
    return msg


# --------------------------------------------------------------------------- joints

def joint_trajectory_from_arrays(names: Sequence[str], times: np.ndarray, positions: np.ndarray,
                                 velocities: np.ndarray | None = None, frame_id: str = '',
                                 stamp: Time | None = None) -> JointTrajectory:
    """JointTrajectory from joint names (n), times from start (K,) s and positions (K, n) rad."""
    times = np.asarray(times, float)
    pos = np.asarray(positions, float)
    if pos.ndim != 2 or pos.shape != (times.shape[0], len(names)) or times.ndim != 1:
        raise ValueError(f'joint trajectory: expected times (K,) and positions (K, {len(names)}),'
                         f' got {times.shape} and {pos.shape}')
    vel = None if velocities is None else np.asarray(velocities, float)
    if vel is not None and vel.shape != pos.shape:
        raise ValueError(f'joint trajectory: velocities {vel.shape} != positions {pos.shape}')
    msg = JointTrajectory(header=header(frame_id, stamp), joint_names=list(names))
    for k, t in enumerate(times):
        pt = JointTrajectoryPoint(positions=pos[k].tolist(), time_from_start=_duration(t))
        if vel is not None:
            pt.velocities = vel[k].tolist()
        msg.points.append(pt)
    return msg


def arrays_from_joint_trajectory(msg: JointTrajectory
                                 ) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray | None]:
    """(names, times (K,), positions (K, n), velocities (K, n) or None) from a JointTrajectory.

    Raises ValueError when a point's position count differs from the joint count.
    """
    names = list(msg.joint_names)
    n = len(names)
    for k, p in enumerate(msg.points):
        if len(p.positions) != n:
            raise ValueError(f'joint trajectory point {k} has {len(p.positions)} positions for '
                             f'{n} joints')
    times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                      for p in msg.points])
    pos = np.array([list(p.positions) for p in msg.points], float).reshape(-1, n)
    have_vel = bool(msg.points) and all(len(p.velocities) == n for p in msg.points)
    vel = (np.array([list(p.velocities) for p in msg.points], float).reshape(-1, n)
           if have_vel else None)
    return names, times, pos, vel


def joint_state(names: Sequence[str], positions: np.ndarray, velocities: np.ndarray | None = None,
                efforts: np.ndarray | None = None, stamp: Time | None = None) -> JointState:
    pos = np.asarray(positions, float).reshape(-1)
    if pos.shape[0] != len(names):
        raise ValueError(f'joint state: {len(names)} names but {pos.shape[0]} positions')
    msg = JointState(header=header('', stamp), name=list(names), position=pos.tolist())
    if velocities is not None:
        msg.velocity = np.asarray(velocities, float).reshape(-1).tolist()
    if efforts is not None:
        msg.effort = np.asarray(efforts, float).reshape(-1).tolist()
    return msg


def arrays_from_joint_state(msg: JointState) -> tuple[list[str], np.ndarray, np.ndarray | None]:
    """(names, positions (n,), velocities (n,) or None)."""
    vel = np.array(msg.velocity, float) if len(msg.velocity) == len(msg.name) else None
    return list(msg.name), np.array(msg.position, float), vel


# --------------------------------------------------------------------------- meshes

def mesh_msg_from_arrays(vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """shape_msgs/Mesh from vertices (V, 3) metres and faces (F, 3) vertex indices."""
    V = np.asarray(vertices, float)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f'mesh: expected vertices (V, 3) and faces (F, 3), got {V.shape} and '
                         f'{F.shape}')
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise ValueError(f'mesh: face indices must be in [0, {len(V)}), '
                         f'got [{F.min()}, {F.max()}]')
    msg = Mesh()
    msg.vertices = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in V]
    msg.triangles = [MeshTriangle(vertex_indices=[int(a), int(b), int(c)]) for a, b, c in F]
    return msg


def arrays_from_mesh_msg(msg: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) from a shape_msgs/Mesh."""
    V = np.array([[p.x, p.y, p.z] for p in msg.vertices], float).reshape(-1, 3)
    F = np.array([list(t.vertex_indices) for t in msg.triangles], np.int64).reshape(-1, 3)
    return V, F


# --------------------------------------------------------------------------- diagnostics

LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}


def diagnostic_status(name: str, level: str | int, message: str,
                      values: Mapping[str, object] | None = None,
                      hardware_id: str = '') -> DiagnosticStatus:
    """DiagnosticStatus; level 'ok'|'warn'|'error'|'stale' or the byte; values stringified
    (floats with repr precision)."""
    lvl = LEVELS[level] if isinstance(level, str) else bytes([int(level)])
    kv = [KeyValue(key=str(k), value=repr(v) if isinstance(v, float) else str(v))
          for k, v in (values or {}).items()]
    return DiagnosticStatus(level=lvl, name=name, message=message, hardware_id=hardware_id,
                            values=kv)


def values_from_diagnostic(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def level_name(status: DiagnosticStatus) -> str:
    """'ok' | 'warn' | 'error' | 'stale' for a DiagnosticStatus."""
    lvl = status.level if isinstance(status.level, bytes) else bytes([status.level])
    for k, v in LEVELS.items():
        if v == lvl:
            return k
    return 'unknown'
