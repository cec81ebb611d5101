"""The config layer of core/kinematics: the arms of cell.yaml (URDF, base pose, flange, home,
joint speed limits, the tool's TCP offset) -> RobotModel, and the reachability test of cell.yaml
(method, tilt tolerance, joint margin, exact-IK settings)."""
from __future__ import annotations

import numpy as np

from cleaning_cell.config import Config, ConfigError, package_root
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.kinematics.reachability import METHODS, Reachability
from cleaning_cell.core.kinematics.registry import make_reachability
from cleaning_cell.core.kinematics.robots import (
    RobotModel,
    build_robot,
    iiwa_urdf_path,
    puma560_urdf_path,
    resolve_urdf,
)


def urdf_path(section: Config, field: str = 'urdf') -> str:
    """The absolute URDF path of ``section``'s ``urdf`` (relative paths: the package root).

    Raises:
        ConfigError: missing, or the file does not exist (names file, field, value).
    """
    try:
        return resolve_urdf(section.get_str(field), package_root())
    except ValueError as exc:
        raise ConfigError(f'{section.source}: field {field!r}: {exc}') from None


def _tool_offset(cfg: Config) -> float:
    """TCP offset along the flange z axis from the ``tool`` section: flange_offset + length."""
    return (cfg.get_float('tool.flange_offset', lo=0.0, hi=1.0)
            + cfg.get_float('tool.length', lo=0.0, hi=2.0))


def load_robot(spec: str | Config, cfg: Config, with_tool: bool | None = None) -> RobotModel:
    """Load a robot by arm name from ``cell.yaml`` or by model name.

    Args:
        spec: ``'cleaner'`` / ``'holder'`` (or any ``robots.<arm>`` of the config): URDF, base
            pose, flange link and home from ``robots.<arm>``; ``'iiwa'`` / ``'puma560'``: the bare
            model with its base frame as world; or a Config section shaped like ``robots.<arm>``.
        cfg: the cell config (cell.yaml): ``tool`` gives the TCP offset.
        with_tool: mount the cleaning tool (TCP = flange + tool.flange_offset + tool.length along
            flange z). Default: True except for the arm named ``'holder'`` (TCP = flange).

    Raises:
        ConfigError: a config field is missing or invalid (names file and field).
        ValueError: unknown robot name or URDF not found.
    """
    if isinstance(spec, Config):
        section, name = spec, spec.source
    elif spec in ('iiwa', 'puma560'):
        section, name = None, spec
    elif cfg.has(f'robots.{spec}'):
        section, name = cfg.section(f'robots.{spec}'), spec
    else:
        arms = list(cfg.get('robots', {}) or {})
        raise ValueError(f"unknown robot {spec!r}: expected 'iiwa', 'puma560' or an arm of "
                         f'{cfg.source} robots {arms}')
    if with_tool is None:
        with_tool = name != 'holder'
    offset = _tool_offset(cfg) if with_tool else 0.0
    if section is None:
        path = iiwa_urdf_path() if spec == 'iiwa' else puma560_urdf_path()
        return build_robot(path, name, offset)
    path = urdf_path(section)
    T = make_transform(section.get_vector('base_xyz', 3), section.get_vector('base_rpy', 3))
    flange = section.get_str('flange_link') if section.has('flange_link') else None
    robot = build_robot(path, name, offset, T_world_base=T, flange_link=flange)
    if section.has('home'):
        home = section.get_vector('home', robot.nq)
        if not robot.within_limits(home):
            raise ConfigError(f'{section.source}: field \'home\': {home} outside the joint '
                              f'limits {robot.lower.round(3).tolist()}..'
                              f'{robot.upper.round(3).tolist()}')
        robot.home = np.asarray(home, float)
    if section.has('velocity_limits_deg_s'):  # the robot's data sheet, not the URDF's
        vel = np.deg2rad(section.get_vector('velocity_limits_deg_s', robot.nq))
        if (vel <= 0).any():
            raise ConfigError(f"{section.source}: field 'velocity_limits_deg_s': must be > 0")
        robot.model.velocityLimit = vel
    return robot

def joint_margin_from_config(cfg: Config) -> float:
    """rad: cell.yaml ``reachability.joint_margin_deg`` (the one joint-limit margin of the cell:
    reachability, path IK), 5 deg when absent."""
    return float(np.radians(cfg.get_float('reachability.joint_margin_deg', 5.0, lo=0.0,
                                          hi=30.0)))

def reachability_from_config(robot: RobotModel, cfg: Config, method: str | None = None,
                             **kw) -> Reachability:
    """make_reachability with method, tilt tolerance, joint margin and exact-IK settings from
    ``cell.yaml``."""
    method = method or cfg.get_str('reachability.method', 'fast', choices=METHODS)
    tol = cfg.get_float('tool.tilt_tolerance_deg', lo=0.0, hi=89.0)
    kw.setdefault('joint_margin', joint_margin_from_config(cfg))
    if method == 'exact':
        kw.setdefault('seeds', cfg.get_int('reachability.exact_seeds', 12, lo=0, hi=1000))
        kw.setdefault('rng_seed', cfg.get_int('reachability.exact_seed', 3))
        kw.setdefault('position_tol', cfg.get_float('reachability.exact_position_tol', 1e-4,
                                                    lo=1e-9, hi=0.01))
    return make_reachability(robot, method, tol, **kw)

