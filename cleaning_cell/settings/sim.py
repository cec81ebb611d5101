"""The config layer of sim/: cell.yaml, sim.yaml (the sim's private constants) and
trajectory.yaml -> the world's, the camera's, the abrasion's and the motion's values, and a
SimSpec (everything a SimCell is built of)."""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.settings.kinematics import load_robot
from cleaning_cell.settings.paths import settings_from_config
from cleaning_cell.settings.perception import camera_from_config
from cleaning_cell.sim.abrasion import AbrasionConstants
from cleaning_cell.sim.camera import Camera
from cleaning_cell.sim.cell import SimCell, SimSpec
from cleaning_cell.sim.motion import MotionSettings
from cleaning_cell.sim.world import ARMS, ArmSpec, SimWorld, ToolGeometry, WorldSpec, resolve_urdf


def _color(cfg: Config, field: str, default: list[float]) -> tuple[float, ...]:
    value = cfg.get(field, default)
    if (not isinstance(value, list) or len(value) != 4
            or not all(isinstance(v, (int, float)) and 0 <= v <= 1 for v in value)):
        raise ConfigError(f'{cfg.source}: field {field!r}: must be 4 numbers in [0, 1], '
                          f'got {value!r}')
    return tuple(float(v) for v in value)


def arm_spec(cell: Config, sim: Config, name: str) -> ArmSpec:
    """Arm ``name`` of cell.yaml ``robots`` (joint speed limits: its own, else sim.yaml's)."""
    r = cell.section(f'robots.{name}')
    urdf = resolve_urdf(r.get_str('urdf'))
    T = make_transform(r.get_vector('base_xyz', 3), r.get_vector('base_rpy', 3))
    flange = r.get_str('flange_link')
    field = f'robots.{name}.velocity_limits_deg_s'
    vel_deg = (cell.get_vector(field, 7) if cell.has(field)
               else sim.get_vector('arms.velocity_limits_deg_s', 7))
    return ArmSpec(urdf, T, flange, tuple(vel_deg), tuple(r.get_vector('home', 7)),
                   r.get_str('joint_prefix'), r.source)


def world_spec(cell: Config, sim: Config) -> WorldSpec:
    """The sim's world of cell.yaml (table, arms, tool, grasp) and sim.yaml (physics step,
    colours, paint, collision mesh).

    Raises:
        ConfigError: a field is missing or out of range (names file, field, value).
    """
    dt = sim.get_float('physics.dt', lo=1e-4, hi=0.05)
    size = cell.get_vector('world.table_size', 3)
    table_color = _color(sim, 'table.color', [0.5] * 3 + [1])
    arms = {name: arm_spec(cell, sim, name) for name in ARMS}
    t = cell.section('tool')
    tool = ToolGeometry(t.get_float('tip_diameter', lo=1e-3, hi=0.5) / 2,
                        t.get_float('length', lo=1e-3, hi=1.0),
                        t.get_float('flange_offset', lo=0.0, hi=0.5))
    tool_color = _color(sim, 'tool.color', [0.3] * 3 + [1])
    grasp = make_transform(cell.get_vector('grasp.xyz', 3), cell.get_vector('grasp.rpy', 3))
    return WorldSpec(
        dt, tuple(size), table_color, arms, tool, tool_color, grasp,
        tuple(sim.get_vector('part.clean_color', 3)),
        tuple(sim.get_vector('part.layer_darkening', 3)),
        sim.get_float('part.layer_thickness', lo=1e-9, hi=1e-2),
        sim.get_int('part.collision_triangles', 1500, lo=50, hi=1_000_000))


def sim_world(cell: Config, sim: Config, vertices: ArrayLike, faces: ArrayLike,
              thickness: ArrayLike) -> SimWorld:
    """A SimWorld of cell.yaml and sim.yaml with the part."""
    return SimWorld(world_spec(cell, sim), vertices, faces, thickness)


def camera(cell: Config, sim: Config) -> Camera:
    """The camera of cell.yaml (intrinsics, pose, noise, seed) lit as sim.yaml says."""
    return Camera(camera_from_config(cell),
                  cell.get_float('camera.depth_noise_sigma_at_1m', lo=0.0, hi=0.1),
                  cell.get_int('camera.seed', lo=0),
                  sim.get_vector('camera.light_direction', 3),
                  sim.get_float('camera.ambient', lo=0.0, hi=2.0),
                  sim.get_float('camera.diffuse', lo=0.0, hi=2.0),
                  sim.get_float('camera.specular', lo=0.0, hi=2.0))


def abrasion_constants(sim: Config, tool_radius: float) -> AbrasionConstants:
    """The abrasion model's constants of sim.yaml ``abrasion`` and ``impedance``."""
    def opt(name: str, default: float, lo: float) -> float:
        field = f'abrasion.{name}'
        return sim.get_float(field, lo=lo) if sim.has(field) else default

    return AbrasionConstants(sim.get_float('abrasion.preston_k', lo=0.0),
                             sim.get_float('abrasion.critical_speed', lo=1e-6),
                             sim.get_float('abrasion.saturation_pressure', lo=1.0),
                             sim.get_float('impedance.max_deviation', lo=1e-5, hi=0.1),
                             sim.get_float('impedance.max_force', lo=0.0),
                             sim.get_float('impedance.effective_mass', lo=1e-3),
                             tool_radius,
                             sim.get_float('abrasion.max_normal_angle_deg', 60.0, lo=0.0,
                                           hi=90.0),
                             opt('force_bandwidth', math.inf, 1e-3),
                             opt('friction', 0.0, 0.0),
                             opt('chatter_deflection', math.inf, 1e-9),
                             opt('loading_speed', 0.0, 0.0),
                             opt('damage_impulse', math.inf, 1e-9),
                             opt('damage_sharpness', 4.0, 1.0),
                             opt('noise', 0.0, 0.0),
                             sim.get_int('abrasion.noise_seed', 0, lo=0))


def motion_settings(sim: Config, traj: Config) -> MotionSettings:
    """The sim's motion settings of sim.yaml; the contact path's approach/retract (distance and
    speed) of trajectory.yaml ``motion.clearance`` / ``approach_speed``, the planner's own."""
    return MotionSettings(
        dt=sim.get_float('physics.dt', lo=1e-4, hi=0.05),
        drive=sim.get_str('physics.drive', choices=('motors', 'kinematic')),
        motor_gain=sim.get_float('physics.motor_position_gain', lo=0.01, hi=1.0),
        realtime=sim.get_bool('physics.realtime'),
        collision_every=sim.get_int('physics.collision_check_every', lo=1, hi=100),
        velocity_tolerance=sim.get_float('arms.velocity_tolerance', lo=1.0, hi=2.0),
        start_tolerance=sim.get_float('arms.start_tolerance', lo=0.0, hi=1.0),
        ik_position_tol=sim.get_float('arms.ik_position_tol', lo=1e-7, hi=0.01),
        ik_orientation_tol=math.radians(sim.get_float('arms.ik_orientation_tol_deg',
                                                      lo=1e-4, hi=10.0)),
        ik_max_iterations=sim.get_int('arms.ik_max_iterations', lo=1, hi=10000),
        ik_damping=sim.get_float('arms.ik_damping', lo=0.0, hi=1.0),
        face_band=sim.get_float('tool.face_band', lo=0.0, hi=0.05),
        damage_force_limit=sim.get_float('part.damage_force_limit', lo=0.0),
        surface_tolerance=sim.get_float('contact.surface_tolerance', lo=0.0, hi=0.1),
        max_tilt=math.radians(sim.get_float('contact.max_tilt_deg', lo=0.0, hi=90.0)),
        max_contact_speed=sim.get_float('contact.max_speed', lo=1e-3, hi=5.0),
        approach_distance=traj.get_float('motion.clearance', lo=1e-3, hi=0.5),
        approach_speed=traj.get_float('motion.approach_speed', lo=1e-3, hi=1.0),
        free_speed_scale=sim.get_float('contact.free_speed_scale', lo=0.01, hi=1.0),
        contact_start_tolerance=sim.get_float('contact.start_tolerance', lo=0.0, hi=0.1),
        leave_distance=sim.get_float('arms.leave_distance', 0.05, lo=0.0, hi=1.0),
        leave_deepen_tolerance=sim.get_float('arms.leave_deepen_tolerance', 0.001,
                                             lo=0.0, hi=0.05))


def sim_spec(cell: Config, sim: Config, traj: Config) -> SimSpec:
    """Everything a SimCell is built of, from cell.yaml, sim.yaml and trajectory.yaml (the path
    IK tracks contact paths with the planner's settings when sim.yaml ``contact.ik`` is
    ``path``)."""
    world = world_spec(cell, sim)
    motion = motion_settings(sim, traj)
    robots = {a: load_robot(a, cell) for a in ARMS}
    track = (settings_from_config(traj, cell).track
             if sim.get_str('contact.ik', 'path', choices=('path', 'pose')) == 'path' else None)
    cam = camera(cell, sim)
    abrasion = abrasion_constants(sim, world.tool.radius)
    face_band = sim.get_float('tool.face_band', lo=0.0, hi=0.05)
    start = {arm: (np.array(sim.get_vector(f'arms.start.{arm}', 7))
                   if sim.has(f'arms.start.{arm}') else None) for arm in ARMS}
    return SimSpec(world, motion, robots, track, cam, abrasion, face_band, start)


def sim_cell(vertices: ArrayLike, faces: ArrayLike, thickness: ArrayLike, cell: Config,
             sim: Config, traj: Config, passes: bool = False) -> SimCell:
    """A SimCell of the three files; ``passes``: ``thickness`` is paint layers per triangle."""
    spec = sim_spec(cell, sim, traj)
    if passes:
        return SimCell.from_passes(vertices, faces, thickness, spec)
    return SimCell(vertices, faces, thickness, spec)
