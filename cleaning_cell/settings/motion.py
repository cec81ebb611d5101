"""The config layer of core/motion: cell.yaml (arms, tool, table, grasp, ``motion_planning``,
the arms' velocity and acceleration limits) -> CellGeometry, a CellCollision on a part mesh,
FreeMotionSettings."""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.motion.collision import (
    ARMS,
    TOOL_TIP_THICKNESS,
    CellCollision,
    CellGeometry,
)
from cleaning_cell.core.motion.free_motion import PLANNERS, FreeMotionPlanner, FreeMotionSettings
from cleaning_cell.settings.kinematics import urdf_path


def cell_geometry(cell: Config) -> CellGeometry:
    """The arms (URDF, base pose), the tool and the table of cell.yaml.

    Raises:
        ConfigError: a field is missing or out of range (names file, field, value).
    """
    urdf, bases = {}, {}
    for arm in ARMS:
        r = cell.section(f'robots.{arm}')
        urdf[arm] = urdf_path(r)
        bases[arm] = make_transform(r.get_vector('base_xyz', 3), r.get_vector('base_rpy', 3))
    t = cell.section('tool')
    radius = t.get_float('tip_diameter', lo=1e-3, hi=0.5) / 2
    length = t.get_float('length', lo=2 * TOOL_TIP_THICKNESS, hi=1.0)
    offset = t.get_float('flange_offset', lo=0.0, hi=0.5)
    size = cell.get_vector('world.table_size', 3)
    if min(size) <= 0:
        raise ConfigError(f"{cell.source}: field 'world.table_size': must be > 0, got {size}")
    return CellGeometry(urdf, bases, radius, length, offset, tuple(size))


def cell_collision(cell: Config, vertices: ArrayLike, faces: ArrayLike,
                   T_flange_part: ArrayLike | None = None, margin: float = 0.0
                   ) -> CellCollision:
    """The cell of cell.yaml with the part mesh; the grasp defaults to ``grasp.xyz/rpy``."""
    if T_flange_part is None:
        T_flange_part = make_transform(cell.get_vector('grasp.xyz', 3),
                                       cell.get_vector('grasp.rpy', 3))
    return CellCollision(cell_geometry(cell), vertices, faces, T_flange_part, margin)


def free_motion_settings(cell: Config) -> FreeMotionSettings:
    """Read and validate ``motion_planning`` and ``robots.<arm>.velocity_limits_deg_s`` /
    ``acceleration_limits_deg_s2``.

    Raises:
        ConfigError: a field is missing or out of range (names file, field, value).
    """
    mp = 'motion_planning'
    if not cell.has(mp):
        raise ConfigError(f'{cell.source}: field {mp!r}: missing')
    vel, acc = {}, {}
    for arm in ARMS:
        for name, out, hi in (('velocity_limits_deg_s', vel, 400.0),
                              ('acceleration_limits_deg_s2', acc, 10000.0)):
            f = f'robots.{arm}.{name}'
            v = np.array(cell.get_vector(f, 7))
            if (v <= 0).any() or (v > hi).any():
                raise ConfigError(f'{cell.source}: field {f!r}: value {v.tolist()} must be '
                                  f'in (0, {hi}]')
            out[arm] = np.radians(v)
    if cell.has(f'{mp}.joint_margin_deg'):
        margin = cell.get_float(f'{mp}.joint_margin_deg', lo=0.0, hi=30.0)
    else:
        margin = cell.get_float('reachability.joint_margin_deg', 5.0, lo=0.0, hi=30.0)
    return FreeMotionSettings(
        planner=cell.get_str(f'{mp}.planner', 'RRTConnect', choices=PLANNERS),
        time_limit=cell.get_float(f'{mp}.time_limit', 2.0, lo=0.01, hi=600.0),
        simplify=cell.get_bool(f'{mp}.simplify', True),
        seed=cell.get_int(f'{mp}.seed', 11, lo=1, hi=2 ** 31 - 1),
        max_step=cell.get_float(f'{mp}.max_step', 0.01, lo=1e-4, hi=0.01),
        collision_margin=cell.get_float(f'{mp}.collision_margin', 0.005, lo=0.0, hi=0.1),
        velocity_scale=cell.get_float(f'{mp}.velocity_scale', 0.5, lo=0.01, hi=1.0),
        acceleration_scale=cell.get_float(f'{mp}.acceleration_scale', 1.0, lo=0.01, hi=1.0),
        sample_dt=cell.get_float(f'{mp}.sample_dt', 0.04, lo=0.001, hi=0.5),
        joint_margin=math.radians(margin),
        velocity_limits=vel, acceleration_limits=acc)


def free_motion_planner(cell: Config, collision: CellCollision) -> FreeMotionPlanner:
    """A FreeMotionPlanner on ``collision`` with cell.yaml's settings."""
    return FreeMotionPlanner(collision, free_motion_settings(cell))
