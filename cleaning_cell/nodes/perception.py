"""The ``perception`` node: on ``perception/observe`` capture a frame, localise the part, segment
the stain and publish the pose, the per-triangle stain map, C_p and a debug image. It also reads
each pass's ``swept_patch_ids`` on ``trajectory/result``: a stained triangle out of view at the
next observation is counted down by the passes the tool swept over it.
"""
from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from cleaning_cell import conversions as conv
from cleaning_cell.config import ConfigError, load_config
from cleaning_cell.configured import node_part_mesh
from cleaning_cell.core.geometry.mesh import MeshError, PartMesh
from cleaning_cell.core.perception.localisation import LocalisationError
from cleaning_cell.core.perception.observation import ObserverStateError
from cleaning_cell.core.perception.stain_segmentation import SegmentationError, overlay
from cleaning_cell.nodes.node_main import run_node
from cleaning_cell.qos import COMMAND, LATCHED, SENSOR
from cleaning_cell.settings.perception import stain_observer

OPTICAL_FRAME = 'camera_color_optical_frame'
SATURATED_LEVEL = 250        # a pixel whose every channel is at least this is white (8 bit)
SATURATED_FRACTION = 0.9     # an image with more such pixels is refused as overexposed
# start-up parameters with their ranges: (lo, hi, unit); checked in __init__ and on change
NUMERIC = {'capture_timeout': (0.05, 120.0, 's'), 'frame_timeout': (0.05, 120.0, 's'),
           'arm_radius': (0.0, 0.5, 'm'), 'n_clusters': (2, 8, 'levels')}


def _descriptor(text: str, lo: float | None = None, hi: float | None = None,
                integer: bool = False) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text)
    if lo is not None and integer:
        d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    elif lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
    return d


class PerceptionNode(Node):
    """Thin adapter: parameters -> messages -> core.perception (localisation, triangle_passes)
    -> messages."""

    def __init__(self) -> None:
        super().__init__('perception')
        self.declare_parameter('part', '', _descriptor(
            'part name in parts.yaml (default: its demo_part); used when part_folder and '
            'mesh_file are empty'))
        self.declare_parameter('part_folder', '', _descriptor(
            'a prepared part folder (tools.prepare_part): only its mesh.ply is read'))
        self.declare_parameter('mesh_file', '', _descriptor(
            'a part mesh (PLY/STL/OBJ, metres); triangle index = patch id'))
        self.declare_parameter('config_file', 'perception.yaml', _descriptor(
            'perception YAML (name in config/ or a path)'))
        self._declare('capture_timeout', 5.0, _descriptor(
            's to wait for camera/capture to answer', 0.05, 120.0))
        self._declare('frame_timeout', 5.0, _descriptor(
            's to wait for a frame received after the request', 0.05, 120.0))
        self.declare_parameter('use_capture_service', True, _descriptor(
            'call camera/capture; false: wait for the next published frame'))
        self.declare_parameter('use_prior', True, _descriptor(
            'start ICP from holder/tcp_pose x grasp (cell.yaml) when a pose was received'))
        self.declare_parameter('remove_arms', True, _descriptor(
            'drop cloud points near the arms (holder/ and cleaner/joint_states + kinematics)'))
        self._declare('arm_radius', 0.085, _descriptor(
            'm, radius of the capsules around the arm links', 0.0, 0.5))
        self._declare('n_clusters', 4, _descriptor(
            'N_c: k-means clusters, passes 0 .. N_c - 1', 2, 8, integer=True))
        self.declare_parameter('state_file', '', _descriptor(
            '.npz keeping the memory of earlier observations (first view\'s palette, passes '
            'and observed flags per triangle) across restarts: loaded at start if it exists, '
            'written after every accepted observation; empty: none'))
        self.add_on_set_parameters_callback(self._check_parameters)

        cfg_name = self.get_parameter('config_file').value
        self.cfg = load_config(cfg_name)
        self.cell = load_config('cell.yaml')
        for arm in ('holder', 'cleaner'):      # as the driver and the trajectory generator
            self.declare_parameter(f'{arm}.joint_prefix',
                                   self.cell.get_str(f'robots.{arm}.joint_prefix'),
                                   ParameterDescriptor(
                                       description=f'{arm} joint names are <prefix>1..7',
                                       read_only=True))
        self._prefix = {a: self.get_parameter(f'{a}.joint_prefix').value
                        for a in ('holder', 'cleaner')}
        self.mesh = self._load_mesh()
        # the core pipeline (localise, segment, fuse, C_p) and its per-triangle state
        self.observer = stain_observer(self.mesh, self.cfg, self.cell)
        self.camera = self.observer.camera
        self._state_file = self.get_parameter('state_file').value
        if self._state_file and os.path.exists(self._state_file):
            self.observer.load_state(self._state_file, self.mesh.name)   # ObserverStateError
            ob = self.observer
            stained = int((ob.passes > 0).sum()) if ob.passes is not None else 0
            self.get_logger().info(
                f'observation memory restored from {self._state_file}: '
                f'{int(ob.observed.sum())} triangles observed, {stained} stained, palette '
                f'{"kept" if ob.palette is not None else "none"}')

        self._lock = threading.Condition()
        self._rgb = self._cloud = self._info = None
        self._holder_pose = None
        self._frame_count = 0                        # clouds received
        self._image_count = 0                        # colour images received
        group = ReentrantCallbackGroup()
        # camera topics: sensor-data QoS (best effort), which a best-effort camera driver
        # feeds and a reliable one (the sim's) matches too
        self.create_subscription(Image, 'camera/color/image_raw', self.on_image, SENSOR,
                                 callback_group=group)
        self.create_subscription(PointCloud2, 'camera/depth/points', self.on_cloud, SENSOR,
                                 callback_group=group)
        self.create_subscription(CameraInfo, 'camera/color/camera_info', self.on_info,
                                 SENSOR, callback_group=group)
        self.create_subscription(PoseStamped, 'holder/tcp_pose', self.on_holder_pose,
                                 SENSOR, callback_group=group)
        self._joints: dict[str, np.ndarray] = {}
        for arm in ('holder', 'cleaner'):
            self.create_subscription(JointState, f'{arm}/joint_states',
                                     lambda m, a=arm: self.on_joint_state(a, m), SENSOR,
                                     callback_group=group)
        self.capture_client = self.create_client(Trigger, 'camera/capture',
                                                 callback_group=group)
        # what the tool swept in each pass: the memory of triangles out of view (dead reckoning)
        self._memory_lock = threading.Lock()
        self.create_subscription(String, 'trajectory/result', self.on_trajectory_result,
                                 COMMAND, callback_group=group)
        self.pub_pose = self.create_publisher(PoseStamped, 'part/pose', LATCHED)
        self.pub_patches = self.create_publisher(PointCloud2, 'stain/patches', LATCHED)
        self.pub_perf = self.create_publisher(DiagnosticStatus, 'cleaning/performance',
                                              LATCHED)
        self.pub_debug = self.create_publisher(Image, 'perception/debug_image', LATCHED)
        self.create_service(Trigger, 'perception/observe', self.on_observe,
                            callback_group=group)
        self.get_logger().info(f'perception ready: part {self.mesh.name!r} '
                               f'({self.mesh.n_faces} triangles), N_c {self._n_clusters()}')

    # ------------------------------------------------------------------ parameters
    def _declare(self, name: str, value, descriptor: ParameterDescriptor) -> None:
        """Declare a numeric parameter; an integer start-up value of a float parameter
        (``-p capture_timeout:=3``) is taken as that float; a value of the wrong type or out
        of range is one ConfigError line (exit 2), not an rclpy traceback."""
        over = self._parameter_overrides.get(name)
        if (over is not None and isinstance(value, float)
                and over.type_ == Parameter.Type.INTEGER):
            self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE,
                                                        float(over.value))
        try:
            self.declare_parameter(name, value, descriptor)
        except (InvalidParameterTypeException, InvalidParameterValueException):
            got = over.value if over is not None else value
            lo, hi, unit = NUMERIC[name]
            kind = 'an integer' if isinstance(value, int) else 'a number'
            raise ConfigError(f'parameter {name}: value {got!r} refused: must be {kind} in '
                              f'[{lo}, {hi}] {unit}') from None

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name in ('capture_timeout', 'frame_timeout') and not (
                    isinstance(p.value, (int, float)) and not isinstance(p.value, bool)
                    and 0.05 <= p.value <= 120.0):
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} must be in [0.05, 120] s, '
                                                  f'got {p.value!r}')
            if p.name == 'n_clusters' and not (isinstance(p.value, int) and 2 <= p.value <= 8):
                return SetParametersResult(successful=False,
                                           reason=f'n_clusters must be in 2..8, got {p.value!r}')
            if p.name == 'n_clusters' and self.executor is not None:
                palette = self.observer.palette
                if palette is not None and p.value != self._n_clusters():
                    return SetParametersResult(successful=False, reason=(
                        f'n_clusters is fixed at {self._n_clusters()} since the first '
                        f'observation: its {len(palette.centres)} colour levels classify every '
                        'later frame (perception.yaml segmentation.keep_palette); to change '
                        'it, restart perception without its state_file'))
            if (p.name in ('part', 'part_folder', 'mesh_file', 'config_file', 'state_file')
                    and self.executor is not None):
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} is read at start-up only')
        return SetParametersResult(successful=True)

    def _n_clusters(self) -> int:
        return int(self.get_parameter('n_clusters').value)

    def _load_mesh(self) -> PartMesh:
        """The part mesh, with the same triangle order as the driver's: a prepared folder's
        mesh.ply, a mesh file, or the parts.yaml part built as tools.prepare_part builds it
        (the stain is never read: perception measures it)."""
        try:
            return node_part_mesh(self.get_parameter('part_folder').value,
                                  self.get_parameter('mesh_file').value,
                                  self.get_parameter('part').value)
        except (MeshError, ValueError, TypeError) as exc:
            raise ConfigError(f'cannot load the part: {exc}') from None

    # ------------------------------------------------------------------ inputs
    def on_image(self, msg: Image) -> None:
        with self._lock:
            self._rgb = msg
            self._image_count += 1
            self._lock.notify_all()

    def on_cloud(self, msg: PointCloud2) -> None:
        with self._lock:
            self._cloud = msg
            self._frame_count += 1
            self._lock.notify_all()

    def on_info(self, msg: CameraInfo) -> None:
        self._info = msg

    def on_holder_pose(self, msg: PoseStamped) -> None:
        self._holder_pose = msg

    def on_joint_state(self, arm: str, msg: JointState) -> None:
        prefix = self._prefix[arm]
        pos = dict(zip(msg.name, msg.position, strict=False))
        names = [f'{prefix}{k}' for k in range(1, 8)]
        if all(n in pos for n in names):
            self._joints[arm] = np.array([pos[n] for n in names])

    # ------------------------------------------------------------------ observe
    def on_observe(self, request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        """Capture, localise, segment, publish; any failure is success=False + the reason."""
        t = {}
        try:
            t0 = time.perf_counter()
            rgb_msg, cloud_msg = self._fresh_frame()
            t['capture'] = time.perf_counter() - t0
            response.success, response.message = self._process(rgb_msg, cloud_msg, t)
        except (LocalisationError, SegmentationError, TimeoutError, ValueError) as exc:
            response.success, response.message = False, str(exc)
        except Exception as exc:  # keep serving whatever happens; say what it was
            self.get_logger().error(f'observe failed unexpectedly: {exc!r}')
            response.success, response.message = False, f'internal error: {exc!r}'
        steps = ', '.join(f'{k} {v:.3f} s' for k, v in t.items())
        if response.success:
            self.get_logger().info(f'observe: ok: {response.message} [{steps}]')
        else:
            self.get_logger().warning(f'observe: refused: {response.message} [{steps}]')
        return response

    def _fresh_frame(self) -> tuple[Image, PointCloud2]:
        """A colour image and cloud received after this request (after calling capture)."""
        with self._lock:
            start, start_image = self._frame_count, self._image_count
        if self.get_parameter('use_capture_service').value:
            timeout = float(self.get_parameter('capture_timeout').value)
            if not self.capture_client.wait_for_service(timeout_sec=min(timeout, 1.0)):
                raise TimeoutError('camera/capture is not available: is the camera driver '
                                   'running?')
            done = threading.Event()
            future = self.capture_client.call_async(Trigger.Request())
            future.add_done_callback(lambda _f: done.set())
            if not done.wait(timeout):
                future.cancel()
                raise TimeoutError(f'camera/capture did not answer within {timeout:g} s')
            result = future.result()
            if result is None or not result.success:
                why = result.message if result is not None else 'no result'
                raise TimeoutError(f'camera/capture failed: {why}')
        timeout = float(self.get_parameter('frame_timeout').value)
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:        # both received after the request, same stamp if possible
                fresh = self._frame_count > start and self._image_count > start_image
                if fresh and self._rgb.header.stamp == self._cloud.header.stamp:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    if fresh:
                        break        # stamps differ: take the latest fresh pair
                    missing = [t for t, n, s0 in (
                        ('camera/depth/points', self._frame_count, start),
                        ('camera/color/image_raw', self._image_count, start_image)) if n <= s0]
                    raise TimeoutError(f'no new frame on {" and ".join(missing)} within '
                                       f'{timeout:g} s of the request')
                self._lock.wait(min(remaining, 0.05))
            return self._rgb, self._cloud

    def _process(self, rgb_msg: Image, cloud_msg: PointCloud2, t: dict
                 ) -> tuple[bool, str]:
        t0 = time.perf_counter()
        rgb = conv.rgb_from_image(rgb_msg)
        cloud = conv.xyz_from_pointcloud2(cloud_msg).astype(np.float64)
        camera = self.camera
        if self._info is not None:
            K, w, h = conv.intrinsics_from_camera_info(self._info)
            camera = camera.with_intrinsics(K, w, h)
        if cloud.shape != (camera.height, camera.width, 3):
            if cloud.size == 0 or not np.isfinite(cloud).any():
                raise LocalisationError('empty cloud: the depth image has no valid points')
            raise ValueError(f'camera/depth/points: expected an organised {camera.height}x'
                             f'{camera.width} cloud, got shape {cloud.shape}')
        if rgb.shape[:2] != (camera.height, camera.width):
            raise ValueError(f'camera/color/image_raw: expected {camera.width}x{camera.height},'
                             f' got {rgb.shape[1]}x{rgb.shape[0]}')
        white = float((rgb.min(axis=2) >= SATURATED_LEVEL).mean()) if rgb.size else 0.0
        if white > SATURATED_FRACTION:       # overexposed: every colour level reads as clean
            raise SegmentationError(
                f'camera/color/image_raw is saturated: {white:.0%} of the pixels are white '
                f'(every channel >= {SATURATED_LEVEL}): overexposed camera or lighting; no '
                'stain can be measured (reduce exposure or light and observe again)')
        prior = None
        if self.get_parameter('use_prior').value and self._holder_pose is not None:
            prior = self.observer.prior_from_flange(
                conv.matrix_from_pose(self._holder_pose.pose))
        joints = dict(self._joints) if self.get_parameter('remove_arms').value else {}
        self.observer.arm_radius = float(self.get_parameter('arm_radius').value)
        t['convert'] = time.perf_counter() - t0

        with self._memory_lock:
            obs = self.observer.observe(rgb, cloud, camera, prior, joints, self._n_clusters())
            t.update(obs.timings)
            t0 = time.perf_counter()
            self._save_state()              # the memory on disk before anything is published
            t['state'] = time.perf_counter() - t0

        t0 = time.perf_counter()
        loc, perf, area = obs.localisation, obs.performance, obs.stained_area
        stamp = cloud_msg.header.stamp
        self.pub_pose.publish(conv.pose_stamped_from_matrix(loc.T_world_part, 'world', stamp))
        self.pub_patches.publish(self._patches_msg(stamp))
        values = {**perf.as_dict(), 'stained_area_m2': area, 'fitness': loc.fitness,
                  'inlier_rmse_m': loc.inlier_rmse}
        self.pub_perf.publish(conv.diagnostic_status(
            'perception', 'ok', 'first observation: no previous stain to compare' if obs.first
            else 'C_p against the previous observation', values))
        self.pub_debug.publish(conv.image_from_rgb(overlay(rgb, obs.frame.segmentation.labels),
                                                   OPTICAL_FRAME, stamp))
        t['publish'] = time.perf_counter() - t0
        n_stained = int((obs.passes > 0).sum())
        n_seen = int(obs.frame.estimate.observed.sum())
        msg = (f'part at fitness {loc.fitness:.2f}, RMSE {loc.inlier_rmse * 1000:.1f} mm'
               f'{" (from prior)" if loc.used_prior else ""}; {n_seen} '
               f'triangles observed, {n_stained} stained ({area * 1e4:.1f} cm^2); '
               f'C_p {perf.c_p:.4f}')
        if obs.reckoned:
            msg += (f'; {obs.reckoned} stained triangles out of view counted down by the '
                    f'passes the tool swept over them')
        if loc.note:
            msg += f'; {loc.note}'
        return True, msg

    def _save_state(self) -> None:
        if not self._state_file:
            return
        try:
            self.observer.save_state(self._state_file, self.mesh.name)
        except OSError as exc:
            self.get_logger().error(f'state file {self._state_file}: write failed: {exc}')

    def on_trajectory_result(self, msg: String) -> None:
        """A pass's final result: its ``swept_patch_ids`` (the triangles the tool swept) are
        counted once per request id, for the triangles out of view at the next observation."""
        try:
            doc = json.loads(msg.data)
        except ValueError:
            return                          # the generator's documents are JSON; not ours
        if (not isinstance(doc, dict) or doc.get('action', 'pass') != 'pass'
                or doc.get('outcome') in ('accepted', 'refused')
                or not doc.get('swept_patch_ids')):
            return
        try:
            with self._memory_lock:
                if self.observer.add_swept(doc['swept_patch_ids'], str(doc.get('request_id', ''))):
                    self._save_state()
        except (ValueError, TypeError) as exc:
            self.get_logger().warn(f'trajectory/result {doc.get("request_id")!r}: '
                                   f'swept_patch_ids ignored: {exc}')

    def _patches_msg(self, stamp) -> PointCloud2:
        """stain/patches: one point per stained triangle (frame ``part``)."""
        passes, observed = self.observer.passes, self.observer.observed
        ids = np.flatnonzero(passes > 0)
        c = self.mesh.face_centroids[ids].astype(np.float32)
        n = self.mesh.face_normals[ids].astype(np.float32)
        return conv.pointcloud2_from_fields({
            'x': c[:, 0], 'y': c[:, 1], 'z': c[:, 2],
            'normal_x': n[:, 0], 'normal_y': n[:, 1], 'normal_z': n[:, 2],
            'area': self.mesh.face_areas[ids].astype(np.float32),
            'triangle_id': ids.astype(np.uint32),
            'passes': passes[ids].astype(np.uint8),
            'observed': observed[ids].astype(np.uint8)}, 'part', stamp)


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT or SIGTERM (exit 0); bad start-up input: one line on
    stderr, exit 2 (nodes/node_main.py)."""
    run_node('perception', PerceptionNode, threads=3, startup_errors=(ObserverStateError,),
             args=args)


if __name__ == '__main__':
    main()
