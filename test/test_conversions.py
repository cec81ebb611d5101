"""Round trips numpy <-> ROS messages (no DDS needed: messages are plain Python objects)."""
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from sensor_msgs.msg import PointCloud2, PointField

from cleaning_cell import conversions as cv
from cleaning_cell.core.geometry.transforms import make_transform

RNG = np.random.default_rng(0)


@pytest.mark.parametrize('dtype', [np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32,
                                   np.float32, np.float64])
def test_pointcloud2_every_datatype_round_trips(dtype):
    values = (RNG.uniform(-100, 100, 50) if np.dtype(dtype).kind == 'f'
              else RNG.integers(np.iinfo(dtype).min, np.iinfo(dtype).max, 50, endpoint=True))
    arr = values.astype(dtype)
    msg = cv.pointcloud2_from_fields({'v': arr, 'w': arr[::-1].copy()}, 'f')
    out = cv.fields_from_pointcloud2(msg)
    assert out['v'].dtype == np.dtype(dtype)
    assert_array_equal(out['v'], arr)
    assert_array_equal(out['w'], arr[::-1])
    assert msg.point_step == 2 * np.dtype(dtype).itemsize


def test_pointcloud2_mixed_fields_layout_and_order():
    f = {'x': np.float32([1, 2]), 'id': np.uint32([7, 8]), 'passes': np.uint8([0, 3]),
         'flag': np.array([True, False]), 'area': np.float64([0.5, 0.25])}
    msg = cv.pointcloud2_from_fields(f, 'part')
    assert [p.name for p in msg.fields] == ['x', 'id', 'passes', 'flag', 'area']
    assert [p.offset for p in msg.fields] == [0, 4, 8, 9, 10]
    assert [p.datatype for p in msg.fields] == [PointField.FLOAT32, PointField.UINT32,
                                                PointField.UINT8, PointField.UINT8,
                                                PointField.FLOAT64]
    assert msg.point_step == 18 and msg.row_step == 36 and msg.is_dense
    out = cv.fields_from_pointcloud2(msg, ['area', 'flag'])
    assert list(out) == ['area', 'flag']
    assert_array_equal(out['flag'], [1, 0])
    assert_array_equal(out['area'], [0.5, 0.25])


def test_pointcloud2_organised_with_nan_and_xyz_helpers():
    pts = RNG.normal(size=(4, 5, 3)).astype(np.float32)
    pts[1, 2] = np.nan
    msg = cv.pointcloud2_from_xyz(pts, 'camera_color_optical_frame')
    assert (msg.height, msg.width, msg.is_dense) == (4, 5, False)
    back = cv.xyz_from_pointcloud2(msg)
    assert back.shape == (4, 5, 3)
    assert_array_equal(np.isnan(back), np.isnan(pts))
    assert_array_equal(back[~np.isnan(back)], pts[~np.isnan(pts)])


def test_pointcloud2_foreign_layout_padding_and_big_endian():
    # a cloud written by another stack: padded points, big-endian, x at offset 4
    n = 3
    dt = np.dtype({'names': ['x', 'y'], 'formats': ['>f4', '>u2'], 'offsets': [4, 12],
                   'itemsize': 16})
    arr = np.zeros(n, dt)
    arr['x'] = [1.5, -2.0, 3.25]
    arr['y'] = [1, 2, 65535]
    msg = PointCloud2(height=1, width=n, is_bigendian=True, point_step=16, row_step=16 * n)
    msg.fields = [PointField(name='x', offset=4, datatype=PointField.FLOAT32, count=1),
                  PointField(name='y', offset=12, datatype=PointField.UINT16, count=1)]
    msg.data = arr.tobytes()
    out = cv.fields_from_pointcloud2(msg)
    assert_array_equal(out['x'], [1.5, -2.0, 3.25])
    assert_array_equal(out['y'], [1, 2, 65535])


def test_pointcloud2_errors_name_the_problem():
    with pytest.raises(ValueError, match="field 'id' has dtype int64"):
        cv.pointcloud2_from_fields({'id': np.arange(3)})
    with pytest.raises(ValueError, match="field 'b' has shape"):
        cv.pointcloud2_from_fields({'a': np.zeros(3, np.float32), 'b': np.zeros(4, np.float32)})
    msg = cv.pointcloud2_from_fields({'a': np.zeros(3, np.float32)})
    with pytest.raises(ValueError, match="no field 'z'"):
        cv.fields_from_pointcloud2(msg, ['z'])
    msg.data = msg.data[:-1]
    with pytest.raises(ValueError, match='data has 11 bytes'):
        cv.fields_from_pointcloud2(msg)


def test_images_rgb_and_depth():
    rgb = RNG.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    msg = cv.image_from_rgb(rgb, 'cam')
    assert (msg.encoding, msg.step) == ('rgb8', 21)
    assert_array_equal(cv.rgb_from_image(msg), rgb)
    bgr = cv.image_from_rgb(rgb[..., ::-1].copy())
    bgr.encoding = 'bgr8'
    assert_array_equal(cv.rgb_from_image(bgr), rgb)
    depth = RNG.uniform(0.3, 3.0, (6, 7)).astype(np.float32)
    depth[0, 0] = np.nan
    d = cv.depth_from_image(cv.image_from_depth(depth))
    assert d.dtype == np.float32
    assert_array_equal(np.isnan(d), np.isnan(depth))
    assert_array_equal(d[1:], depth[1:])
    with pytest.raises(ValueError, match="encoding 'mono8' is not a colour"):
        bad = cv.image_from_rgb(rgb)
        bad.encoding = 'mono8'
        cv.rgb_from_image(bad)
    with pytest.raises(ValueError, match=r'rgb: expected \(H, W, 3\) uint8'):
        cv.image_from_rgb(rgb.astype(np.float32))


def test_image_row_padding_and_16uc1():
    from sensor_msgs.msg import Image
    # 2 rows of 3 rgb8 pixels (9 bytes) padded to a step of 12 bytes
    raw = np.zeros((2, 12), np.uint8)
    raw[:, :9] = np.arange(18).reshape(2, 9)
    msg = Image(height=2, width=3, encoding='rgb8', step=12, data=raw.tobytes())
    assert_array_equal(cv.rgb_from_image(msg), np.arange(18).reshape(2, 3, 3))
    mm = np.array([[0, 1000], [1500, 65535]], '<u2')
    msg = Image(height=2, width=2, encoding='16UC1', step=4, data=mm.tobytes())
    d = cv.depth_from_image(msg)
    assert np.isnan(d[0, 0]) and d[0, 1] == 1.0 and d[1, 0] == 1.5


def test_camera_info_round_trip():
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    K2, w, h = cv.intrinsics_from_camera_info(cv.camera_info(640, 480, K, 'cam'))
    assert (w, h) == (640, 480)
    assert_array_equal(K2, K)


def test_poses_round_trip():
    Ts = [make_transform(RNG.normal(size=3), RNG.uniform(-3, 3, 3)) for _ in range(5)]
    for T in Ts:
        assert_allclose(cv.matrix_from_pose(cv.pose_from_matrix(T)), T, atol=1e-12)
    msg = cv.pose_array_from_matrices(Ts, 'world')
    assert msg.header.frame_id == 'world' and len(msg.poses) == 5
    assert_allclose(cv.matrices_from_pose_array(msg), np.array(Ts), atol=1e-12)
    ps = cv.pose_stamped_from_matrix(Ts[0], 'part', cv.stamp_from_seconds(12.5))
    assert (ps.header.stamp.sec, ps.header.stamp.nanosec) == (12, 500_000_000)
    with pytest.raises(ValueError, match=r'expected a \(4, 4\) transform, got \(3, 3\)'):
        cv.pose_from_matrix(np.eye(3))
    bad = cv.pose_from_matrix(np.eye(4))
    bad.orientation.w = 0.0
    with pytest.raises(ValueError, match='not a valid quaternion'):
        cv.matrix_from_pose(bad)


def test_path_carries_times():
    times = np.array([0.0, 0.25, 0.5, 2.0])
    poses = np.array([make_transform((t, 0, 0), (0, 0, t)) for t in times])
    msg = cv.path_from_poses(times, poses, 'world', cv.stamp_from_seconds(100.0))
    t2, p2 = cv.poses_from_path(msg)
    assert_allclose(t2, times, atol=1e-9)
    assert_allclose(p2, poses, atol=1e-12)
    with pytest.raises(ValueError, match='non-decreasing'):
        cv.path_from_poses(times[::-1], poses)


def test_joint_trajectory_and_state():
    names = [f'cleaner_joint_{i}' for i in range(1, 8)]
    times = np.array([0.5, 1.0, 1.75])
    pos = RNG.uniform(-1, 1, (3, 7))
    vel = RNG.uniform(-1, 1, (3, 7))
    msg = cv.joint_trajectory_from_arrays(names, times, pos, vel)
    n2, t2, p2, v2 = cv.arrays_from_joint_trajectory(msg)
    assert n2 == names
    assert_allclose(t2, times, atol=1e-9)
    assert_array_equal(p2, pos)
    assert_array_equal(v2, vel)
    assert cv.arrays_from_joint_trajectory(cv.joint_trajectory_from_arrays(names, times, pos))[3] \
        is None
    msg.points[1].positions = [0.0] * 6
    with pytest.raises(ValueError, match='point 1 has 6 positions for 7 joints'):
        cv.arrays_from_joint_trajectory(msg)
    js = cv.joint_state(names, pos[0], vel[0])
    n3, p3, v3 = cv.arrays_from_joint_state(js)
    assert n3 == names
    assert_array_equal(p3, pos[0])
    assert_array_equal(v3, vel[0])
    with pytest.raises(ValueError, match='7 names but 6 positions'):
        cv.joint_state(names, pos[0, :6])


def test_mesh_round_trip_and_index_check():
    V = RNG.normal(size=(10, 3))
    F = RNG.integers(0, 10, (12, 3))
    V2, F2 = cv.arrays_from_mesh_msg(cv.mesh_msg_from_arrays(V, F))
    assert_array_equal(V2, V)
    assert_array_equal(F2, F)
    with pytest.raises(ValueError, match=r'face indices must be in \[0, 10\)'):
        cv.mesh_msg_from_arrays(V, F + 5)


def test_diagnostics_and_stamps():
    st = cv.diagnostic_status('driver', 'error', 'refused', {'command_id': '3.000000001',
                                                             'peak_force': 12.25})
    assert cv.level_name(st) == 'error'
    assert cv.values_from_diagnostic(st) == {'command_id': '3.000000001', 'peak_force': '12.25'}
    assert cv.stamp_id(cv.stamp_from_seconds(3.000000001)) == '3.000000001'
    assert cv.seconds_from_stamp(cv.stamp_from_seconds(7.25)) == 7.25
    with pytest.raises(ValueError, match='finite and >= 0'):
        cv.stamp_from_seconds(float('nan'))
