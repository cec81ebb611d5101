"""The config layer of core/paths: trajectory.yaml and cell.yaml -> TrajectorySettings, the
process parameters of process.yaml, the arms' joint speed limits and the grasp of cell.yaml."""
from __future__ import annotations

from dataclasses import fields

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.paths.joint_path import TrackSettings
from cleaning_cell.core.paths.oscillation import ProcessParameters, validate_process
from cleaning_cell.core.paths.pass_planner import TrajectorySettings
from cleaning_cell.core.paths.pass_stages import STAGES
from cleaning_cell.core.paths.raster import RasterSettings


def process_from_config(cfg: Config, section: str = 'process') -> ProcessParameters:
    """ProcessParameters from a config section (default ``process`` of config/process.yaml);
    every field must be given.

    Raises:
        ConfigError: unknown or missing field or a value out of range (names file, field,
            value).
    """
    sec = cfg.section(section)
    try:
        validate_process(sec.data, f'{cfg.source}: section {section!r}')
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    missing = [f.name for f in fields(ProcessParameters) if f.name not in sec.data]
    if missing:
        raise ConfigError(f'{cfg.source}: section {section!r}: process parameter(s) {missing} '
                          'missing')
    return ProcessParameters(**sec.data)

def settings_from_config(traj: Config, cell: Config) -> TrajectorySettings:
    """TrajectorySettings from config/trajectory.yaml and the ``tool`` of config/cell.yaml.

    Raises:
        ConfigError: a field is missing or out of range (names file, field and value).
    """
    d = cell.get_float('tool.tip_diameter', lo=1e-3, hi=0.5)
    tilt = np.radians(cell.get_float('tool.tilt_tolerance_deg', lo=0.0, hi=45.0))
    overlap = traj.get_float('raster.overlap', lo=0.0, hi=0.9)
    spacing = d * (1.0 - overlap)
    raster = RasterSettings(
        line_spacing=spacing,
        footprint_radius=0.5 * d,
        waypoint_spacing=traj.get_float('raster.waypoint_spacing', lo=1e-4, hi=0.2),
        direction=traj.get_str('raster.direction', choices=('principal', 'fixed')),
        fixed_direction=tuple(traj.get_vector('raster.fixed_direction', 3)),
        per_island=traj.get_bool('raster.per_island'),
        slope_percentile=traj.get_float('raster.slope_percentile', lo=0.0, hi=100.0),
        min_spacing_factor=traj.get_float('raster.min_spacing_factor', lo=0.05, hi=1.0),
        max_clean_gap=traj.get_float('raster.max_clean_gap', lo=0.0, hi=1.0),
        link_max=spacing * traj.get_float('raster.link_max_factor', lo=1.0, hi=20.0),
        island_gap=traj.get_float('raster.island_gap', 0.0, lo=0.0, hi=0.2))
    if np.linalg.norm(raster.fixed_direction) < 1e-9:
        raise ConfigError(f'{traj.source}: field \'raster.fixed_direction\': must be non-zero')
    track = TrackSettings(
        position_tol=traj.get_float('ik.position_tol', lo=1e-6, hi=0.01),
        axis_tol=np.radians(traj.get_float('ik.axis_tol_deg', lo=0.01, hi=10.0)),
        roll_weight=traj.get_float('ik.roll_weight', lo=0.0, hi=1.0),
        max_joint_step=np.radians(traj.get_float('ik.max_joint_step_deg', lo=0.1, hi=90.0)),
        jump_ratio=traj.get_float('ik.jump_ratio', lo=0.0, hi=20.0),
        max_iterations=traj.get_int('ik.max_iterations', lo=1, hi=1000),
        restarts=traj.get_int('ik.restarts', lo=0, hi=100),
        seed=traj.get_int('ik.seed'),
        limit_margin=float(np.radians(cell.get_float('reachability.joint_margin_deg', 5.0,
                                                     lo=0.0, hi=30.0))))
    return TrajectorySettings(
        raster=raster, track=track,
        refine_levels=traj.get_int('raster.refine_levels', lo=0, hi=4),
        min_segment_length=traj.get_float('segments.min_length', lo=0.0, hi=1.0),
        normal_window=traj.get_int('segments.normal_window', lo=1, hi=101),
        tilt_tolerance=float(tilt),
        tilt_margin=traj.get_float('segments.tilt_margin', lo=0.0, hi=1.0),
        clearance=traj.get_float('motion.clearance', lo=1e-3, hi=0.5),
        approach_height=traj.get_float('motion.approach_height', lo=1e-3, hi=1.0),
        approach_speed=traj.get_float('motion.approach_speed', lo=1e-3, hi=1.0),
        transit_speed=traj.get_float('motion.transit_speed', lo=1e-3, hi=2.0),
        transit_spacing=traj.get_float('motion.transit_spacing', lo=1e-3, hi=0.5),
        velocity_limits=tuple(arm_velocity_limits(cell, 'cleaner')),
        velocity_scale=traj.get_float('motion.velocity_scale', lo=0.01, hi=1.0),
        min_coverage=traj.get_float('coverage.min_coverage', lo=0.0, hi=1.0),
        touch_up_rounds=traj.get_int('coverage.touch_up_rounds', lo=0, hi=2),
        max_dabs=traj.get_int('coverage.max_dabs', lo=0, hi=1000),
        tool_radius=0.5 * d,
        tool_length=cell.get_float('tool.length', lo=1e-3, hi=1.0),
        tool_side_depth=traj.get_float('segments.tool_side_depth', lo=0.0, hi=0.05),
        tool_side_margin=traj.get_float('segments.tool_side_margin', lo=0.0, hi=0.05),
        pipeline=_pipeline_from_config(traj))


def _pipeline_from_config(traj: Config) -> tuple[str, ...]:
    """trajectory.yaml ``pipeline``: the pass stages' names, in order (pass_stages.STAGES).

    Raises:
        ConfigError: not a list of known stage names (names file, field and value).
    """
    names = traj.get('pipeline')
    if (not isinstance(names, list) or not names
            or not all(isinstance(n, str) and n in STAGES for n in names)):
        raise ConfigError(f"{traj.source}: field 'pipeline': must be a list of pass stages "
                          f'{sorted(STAGES)}, got {names!r}')
    return tuple(names)


def arm_velocity_limits(cell: Config, arm: str) -> NDArray[np.float64]:
    """(7,) rad/s joint speed limits of an arm: cell.yaml ``robots.<arm>.velocity_limits_deg_s``.

    Raises:
        ConfigError: missing, not 7 numbers, or not all > 0 (names file, field, value).
    """
    field_name = f'robots.{arm}.velocity_limits_deg_s'
    vel = cell.get_vector(field_name, 7)
    if min(vel) <= 0:
        raise ConfigError(f'{cell.source}: field {field_name!r}: must be > 0, got {vel}')
    return np.radians(vel)


def grasp_from_config(cell: Config) -> NDArray[np.float64]:
    """(4, 4) T_flange_part: the part frame in the holder's flange frame (cell.yaml ``grasp``)."""
    return make_transform(cell.get_vector('grasp.xyz', 3), cell.get_vector('grasp.rpy', 3))

