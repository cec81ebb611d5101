"""Robot models: the iiwa URDF the sim loads, the Puma 560 URDF against its DH table, TCP."""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.configured import load_robot
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.kinematics.robots import iiwa_urdf_path, puma560_urdf_path, resolve_urdf

# Corke's mdl_puma560 (standard DH), the table the packaged URDF was written from.
DH_A = [0, 0.4318, 0.0203, 0, 0, 0]
DH_D = [0, 0, 0.15005, 0.4318, 0, 0]
DH_ALPHA = [math.pi / 2, 0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0]
DH_QLIM_DEG = [(-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266)]


def dh_link(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH A = Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def urdf_limits(path: str) -> tuple[np.ndarray, np.ndarray]:
    root = ET.parse(path).getroot()
    joints = [j for j in root.iter('joint') if j.get('type') == 'revolute']
    lo = [float(j.find('limit').get('lower')) for j in joints]
    hi = [float(j.find('limit').get('upper')) for j in joints]
    return np.array(lo), np.array(hi)


@pytest.fixture(scope='module')
def cell() -> Config:
    return load_config('cell.yaml')


@pytest.fixture(scope='module')
def cleaner(cell):
    return load_robot('cleaner', cell)


@pytest.fixture(scope='module')
def puma(cell):
    return load_robot('puma560', cell)


def test_iiwa_is_the_pybullet_file_the_sim_loads(cleaner):
    import pybullet_data

    assert iiwa_urdf_path() == os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa/model.urdf')
    assert os.path.samefile(cleaner.urdf_path, iiwa_urdf_path())
    assert cleaner.kind == 'iiwa' and cleaner.nq == 7
    assert cleaner.joint_names == [f'lbr_iiwa_joint_{i}' for i in range(1, 8)]


def test_limits_are_read_from_the_urdf(cleaner, puma):
    for robot, path in ((cleaner, iiwa_urdf_path()), (puma, puma560_urdf_path())):
        lo, hi = urdf_limits(path)
        assert_allclose(robot.lower, lo, atol=1e-12)
        assert_allclose(robot.upper, hi, atol=1e-12)
    assert_allclose(np.degrees(cleaner.upper), [170, 120, 170, 120, 170, 120, 175], atol=1e-6)
    assert_allclose(np.degrees(cleaner.lower), -np.degrees(cleaner.upper))
    assert_allclose(np.degrees(np.c_[puma.lower, puma.upper]), DH_QLIM_DEG, atol=1e-9)
    assert np.all(cleaner.velocity_limits > 0) and cleaner.velocity_limits.shape == (7,)


def test_iiwa_link_lengths_at_zero(cleaner):
    # straight up: shoulder 0.36, upper arm 0.42, forearm 0.40, wrist to link_7 0.081
    assert_allclose(cleaner.fk_flange(np.zeros(7))[:3, 3], [0, 0, 1.261], atol=1e-9)
    O = cleaner.joint_origins(np.zeros(7))
    assert_allclose(O[[1, 3, 5], 2], [0.36, 0.78, 1.18], atol=1e-9)


def test_puma_urdf_equals_dh_product(puma):
    rng = np.random.default_rng(11)
    pedestal = puma.model.jointPlacements[1].translation
    assert_allclose(pedestal, [0, 0, 0.672])
    for _ in range(25):
        q = rng.uniform(puma.lower, puma.upper)
        T = make_transform((0, 0, 0.672))
        for i in range(6):
            T = T @ dh_link(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
        assert_allclose(puma.fk_flange(q), T, atol=1e-12)


def test_tcp_offset_from_tool_config(cleaner, puma, cell):
    offset = cell.get_float('tool.flange_offset') + cell.get_float('tool.length')
    assert cleaner.tcp_offset == pytest.approx(0.145) and cleaner.tcp_offset == offset
    rng = np.random.default_rng(2)
    for robot in (cleaner, puma):
        q = rng.uniform(robot.lower, robot.upper)
        assert_allclose(robot.fk(q), robot.fk_flange(q) @ make_transform((0, 0, offset)),
                        atol=1e-12)
    holder = load_robot('holder', cell)
    assert holder.tcp_offset == 0.0
    assert_allclose(holder.fk(holder.home), holder.fk_flange(holder.home))


def test_base_pose_and_home_from_config(cleaner, cell):
    T = make_transform(cell.get_vector('robots.cleaner.base_xyz', 3),
                       cell.get_vector('robots.cleaner.base_rpy', 3))
    assert_allclose(cleaner.T_world_base, T)
    assert_allclose(cleaner.home, cell.get_vector('robots.cleaner.home', 7))
    assert_allclose(cleaner.fk_world(cleaner.home), T @ cleaner.fk(cleaner.home))


def test_jacobian_matches_finite_differences(cleaner, puma):
    rng = np.random.default_rng(5)
    for robot in (cleaner, puma):
        q = rng.uniform(robot.lower, robot.upper)
        J = robot.jacobian(q)
        eps = 1e-7
        for j in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[j] = eps
            Tp, Tm = robot.fk(q + dq), robot.fk(q - dq)
            assert_allclose(J[:3, j], (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps), atol=1e-6)
            dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * eps) @ robot.fk(q)[:3, :3].T
            assert_allclose(J[3:, j], [dR[2, 1], dR[0, 2], dR[1, 0]], atol=1e-6)


def test_bad_inputs_raise_clear_errors(cell, cleaner, tmp_path):
    with pytest.raises(ValueError, match="unknown robot 'nope'"):
        load_robot('nope', cell)
    with pytest.raises(ValueError, match=r'q must have shape \(7,\), got \(6,\)'):
        cleaner.fk(np.zeros(6))
    with pytest.raises(ValueError, match="URDF 'package:data/missing.urdf' not found"):
        resolve_urdf('package:data/missing.urdf')
    arm = Config({'urdf': 'package:data/missing.urdf', 'base_xyz': [0, 0, 0],
                  'base_rpy': [0, 0, 0]}, 'cell.yaml[robots.x]')
    with pytest.raises(ConfigError, match=r"cell.yaml\[robots.x\].*'urdf'.*missing.urdf"):
        load_robot(arm, cell)
    arm = Config({'urdf': 'package:data/puma560.urdf', 'base_xyz': [0, 0],
                  'base_rpy': [0, 0, 0]}, 'cell.yaml[robots.p]')
    with pytest.raises(ConfigError, match="'base_xyz'"):
        load_robot(arm, cell)
    arm = Config({'urdf': 'package:data/puma560.urdf', 'base_xyz': [0, 0, 0],
                  'base_rpy': [0, 0, 0], 'home': [0, 0, 0, 0, 0, 5.0]}, 'cell.yaml[robots.p]')
    with pytest.raises(ConfigError, match="'home'.*outside the joint limits"):
        load_robot(arm, cell)


def test_packaged_puma_resolves_by_prefix(cell):
    assert os.path.samefile(resolve_urdf('package:data/puma560.urdf'), puma560_urdf_path())
    arm = Config({'urdf': 'package:data/puma560.urdf', 'base_xyz': [0.1, 0.2, 0.0],
                  'base_rpy': [0, 0, 0.5]}, 'test')
    robot = load_robot(arm, cell)
    assert robot.kind == 'puma560' and robot.nq == 6
    assert_allclose(robot.T_world_base, make_transform((0.1, 0.2, 0.0), (0, 0, 0.5)))
