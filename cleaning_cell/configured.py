"""The config layer's factories: core and sim objects built from the cell's files in config/.

``core/`` and ``sim/`` read no file and parse no configuration (test_no_file_reads,
test_layers): they take values and dataclasses, which the parsers of
:mod:`cleaning_cell.settings` make from config mappings. The entry points (nodes, tools, the
job, benches) and the tests build them here, from ``cell.yaml``, ``trajectory.yaml``,
``process.yaml``, ``parts.yaml``, ``planner.yaml`` and ``sim.yaml`` (or the files named)::

    planner = configured.pass_planner(mesh)        # cleaner, settings, process, grasp
    prepared = configured.build_part('demo_bowl')  # parts.yaml, tip area of cell.yaml

Each function loads what it needs (``load_config`` caches nothing: a file read is cheap next to
what is built from it).
"""
from __future__ import annotations

import os

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.config import Config, load_config
from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.parts import PreparedPart
from cleaning_cell.core.kinematics import robots as _robots
from cleaning_cell.core.paths import pass_planner as _pp
from cleaning_cell.core.paths.oscillation import ProcessParameters
from cleaning_cell.core.perception.camera_model import CameraModel
from cleaning_cell.settings import geometry as _geo
from cleaning_cell.settings import kinematics as _kin
from cleaning_cell.settings import paths as _paths
from cleaning_cell.settings import perception as _perc
from cleaning_cell.settings.paths import process_from_config

PathLike = str | os.PathLike


def load_process(path: PathLike = 'process.yaml', section: str = 'process') -> ProcessParameters:
    """The process parameters of ``path`` (default config/process.yaml)."""
    return process_from_config(load_config(path), section)


def load_robot(spec: str | Config = 'cleaner', cfg: Config | None = None,
               with_tool: bool | None = None) -> _robots.RobotModel:
    """:func:`settings.kinematics.load_robot` with cell.yaml (default)."""
    return _kin.load_robot(spec, cfg if cfg is not None else load_config('cell.yaml'),
                              with_tool)


def camera_from_config(cfg: Config | None = None) -> CameraModel:
    """The cell camera of cell.yaml (default)."""
    return _perc.camera_from_config(cfg if cfg is not None else load_config('cell.yaml'))


def settings_from_config(traj: Config | None = None, cell: Config | None = None
                         ) -> _pp.TrajectorySettings:
    """TrajectorySettings of trajectory.yaml and cell.yaml (defaults)."""
    return _paths.settings_from_config(
        traj if traj is not None else load_config('trajectory.yaml'),
        cell if cell is not None else load_config('cell.yaml'))


def grasp_from_config(cell: Config | None = None) -> NDArray[np.float64]:
    """(4, 4) T_flange_part of cell.yaml (default) ``grasp``."""
    return _paths.grasp_from_config(cell if cell is not None else load_config('cell.yaml'))


def pass_planner(mesh: PartMesh, cleaner: _robots.RobotModel | None = None,
                 settings: _pp.TrajectorySettings | None = None,
                 process: ProcessParameters | None = None,
                 holder: _robots.RobotModel | None = None,
                 T_flange_part: NDArray[np.float64] | None = None) -> _pp.PassPlanner:
    """A PassPlanner on ``mesh``; what is not given comes from the config files (cleaner of
    cell.yaml, trajectory.yaml, process.yaml, the grasp of cell.yaml when a holder is)."""
    cell = load_config('cell.yaml')
    if holder is not None and T_flange_part is None:
        T_flange_part = _paths.grasp_from_config(cell)
    return _pp.PassPlanner(
        mesh, cleaner if cleaner is not None else _kin.load_robot('cleaner', cell),
        settings if settings is not None else settings_from_config(cell=cell),
        process if process is not None else load_process(),
        holder, T_flange_part)


def setup_planner(planner: Config | None = None, cell: Config | None = None,
                  tool_speed: float | None = None, settings=None):
    """A SetupPlanner from planner.yaml's ``setup_planner.ros__parameters``, cell.yaml and the
    process parameters' speed (defaults)."""
    from cleaning_cell.settings.setups import setup_planner as _setup_planner  # noqa: PLC0415

    if planner is None:
        planner = load_config('planner.yaml').section('setup_planner.ros__parameters')
    return _setup_planner(
        planner, cell if cell is not None else load_config('cell.yaml'),
        tool_speed if tool_speed is not None else load_process().speed, settings)


def sim_cell(vertices, faces, thickness, cell: Config | None = None, sim: Config | None = None,
             traj: Config | None = None, passes: bool = False):
    """A SimCell with cell.yaml, sim.yaml and trajectory.yaml (defaults); ``passes``: the
    stain is paint layers per triangle (:meth:`SimCell.from_passes`), else thickness (m)."""
    from cleaning_cell.settings.sim import sim_cell as _sim_cell  # noqa: PLC0415

    return _sim_cell(vertices, faces, thickness,
                     cell if cell is not None else load_config('cell.yaml'),
                     sim if sim is not None else load_config('sim.yaml'),
                     traj if traj is not None else load_config('trajectory.yaml'), passes)


def sim_cell_from_passes(vertices, faces, passes, cell: Config | None = None,
                         sim: Config | None = None, traj: Config | None = None):
    """:func:`sim_cell` with the stain as paint layers per triangle."""
    return sim_cell(vertices, faces, passes, cell, sim, traj, passes=True)


def part_names(config: PathLike = 'parts.yaml') -> list[str]:
    """Names of the parts of parts.yaml (or ``config``)."""
    return _geo.part_names(load_config(config))


def demo_part_name(config: PathLike = 'parts.yaml') -> str:
    """The demo part of parts.yaml (or ``config``)."""
    return _geo.demo_part_name(load_config(config))


def tip_area() -> float:
    """m^2, the tool tip area of cell.yaml."""
    return _geo.tip_area(load_config('cell.yaml'))


def build_part(part: str, config: PathLike = 'parts.yaml', **overrides) -> PreparedPart:
    """:func:`settings.geometry.build_part` of parts.yaml (or ``config``) with cell.yaml's
    tip area."""
    return _geo.build_part(part, load_config(config), tip_area=tip_area(), **overrides)


def prepare_part(part: str | None = None, out: PathLike = 'out/parts', *,
                 config: PathLike = 'parts.yaml', **kwargs) -> PreparedPart:
    """:func:`settings.geometry.prepare_part` with parts.yaml (or ``config``) and cell.yaml's
    tip area."""
    parts = load_config(config) if part is not None else None
    return _geo.prepare_part(part, out, parts=parts, tip_area=tip_area(), **kwargs)


def node_part_mesh(part_folder: str = '', mesh_file: str = '', part: str = '') -> PartMesh:
    """:func:`settings.geometry.node_part_mesh` with parts.yaml and cell.yaml's tip area for
    a part name."""
    return _geo.node_part_mesh(part_folder, mesh_file, part, parts=load_config('parts.yaml'),
                                 tip_area=tip_area())


def stain_for(part_name: str, mesh: PartMesh, config: PathLike = 'parts.yaml') -> np.ndarray:
    """The stain of parts.yaml's (or ``config``'s) ``parts.<part_name>.stain`` on ``mesh``."""
    return _geo.stain_for(part_name, mesh, load_config(config))
