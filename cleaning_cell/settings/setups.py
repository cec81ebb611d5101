"""The config layer of core/setups: planner.yaml (``setup_planner.ros__parameters``: space,
sampling, search, cost, holder) and cell.yaml -> SetupSpace, PlannerSettings, CostModel and a
configured SetupPlanner; the ``executor`` section (where candidate setups are evaluated) ->
ExecutorSettings."""
from __future__ import annotations

import math

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.setups.candidate_executor import EXECUTORS, ExecutorSettings
from cleaning_cell.core.setups.cost_model import CostModel
from cleaning_cell.core.setups.setup_planning import (
    BOUNDS,
    BRANCHINGS,
    CONFIRM,
    KEEP_MODES,
    SAMPLERS,
    SOLVERS,
    PlannerSettings,
    SetupPlanner,
    make_holder_check,
)
from cleaning_cell.core.setups.setup_sampling import DESCENT_VARIANTS
from cleaning_cell.core.setups.setup_space import KNOWN_AXES, Axis, SetupSpace
from cleaning_cell.settings.kinematics import load_robot, reachability_from_config


def setup_space_from_config(cfg: Config, prefix: str = 'space') -> SetupSpace:
    """SetupSpace from a config section (flat lists, so the same keys work as ROS parameters)::

        space:
          axes: [x, y, alpha]
          lo: [0.0, 0.0, 0.0]
          hi: [1.0, 1.0, 6.283185307179586]
          periodic: [false, false, true]
          region_xyz: [-0.5, -0.5, 0.0]     # T_world_region (rpy optional: region_rpy)
          rest_xyz: [0.0, 0.0, 0.3]         # T_rest (rpy optional: rest_rpy)
    """
    names = cfg.get(f'{prefix}.axes')
    if (not isinstance(names, list) or not names
            or not all(isinstance(n, str) for n in names)):
        raise ConfigError(f'{cfg.source}: field {prefix + ".axes"!r}: must be a non-empty list '
                          f'of axis names {list(KNOWN_AXES)}, got {names!r}')
    d = len(names)
    lo = cfg.get_vector(f'{prefix}.lo', d)
    hi = cfg.get_vector(f'{prefix}.hi', d)
    per = cfg.get(f'{prefix}.periodic')
    if not isinstance(per, list) or len(per) != d or not all(isinstance(p, bool) for p in per):
        raise ConfigError(f'{cfg.source}: field {prefix + ".periodic"!r}: must be a list of {d} '
                          f'booleans, got {per!r}')
    axes = []
    for i, name in enumerate(names):
        try:
            axes.append(Axis(name, lo[i], hi[i], per[i]))
        except ValueError as exc:
            raise ConfigError(f'{cfg.source}: field {prefix!r}: {exc}') from None
    if len(set(names)) != d:
        raise ConfigError(f'{cfg.source}: field {prefix + ".axes"!r}: axes repeat: {names}')
    region = make_transform(cfg.get_vector(f'{prefix}.region_xyz', 3, [0.0, 0.0, 0.0]),
                            cfg.get_vector(f'{prefix}.region_rpy', 3, [0.0, 0.0, 0.0]))
    rest = make_transform(cfg.get_vector(f'{prefix}.rest_xyz', 3, [0.0, 0.0, 0.0]),
                          cfg.get_vector(f'{prefix}.rest_rpy', 3, [0.0, 0.0, 0.0]))
    return SetupSpace(axes, region, rest)

def cost_model_from_config(planner: Config, cell: Config | None, tool_speed: float
                           ) -> CostModel:
    """CostModel from the ``cost`` section of the planner config and ``tool.tip_diameter`` of
    the cell config (``cost.tip_diameter`` in the planner config overrides it); ``tool_speed``
    (m/s) is the contact speed the paths are driven at: the process parameters' ``speed``
    (process.yaml, or the learned process), the one source of that fact."""
    t_s = planner.get_float('cost.setup_time', lo=0.0, hi=1e5)
    v = float(tool_speed)
    overlap = planner.get_float('cost.overlap', lo=0.0, hi=0.95)
    t_r = planner.get_float('cost.reposition_time', lo=0.0, hi=1e4)
    if planner.has('cost.tip_diameter'):
        d = planner.get_float('cost.tip_diameter', lo=1e-3, hi=0.5)
    elif cell is not None:
        d = cell.get_float('tool.tip_diameter', lo=1e-3, hi=0.5)
    else:
        raise ConfigError(f'{planner.source}: field \'cost.tip_diameter\': missing and no cell '
                          f'config given for tool.tip_diameter')
    return CostModel(setup_time=t_s, tool_width=d * (1.0 - overlap), tool_speed=v,
                     reposition_time=t_r)

def settings_from_config(cfg: Config) -> PlannerSettings:
    """PlannerSettings from the ``sampling`` and ``search`` sections of planner.yaml.

    Raises:
        ConfigError: a field is missing, of the wrong type or out of range (names it).
    """
    base = PlannerSettings()
    counts = cfg.get('sampling.coarse_counts', list(base.coarse_counts))
    if (not isinstance(counts, list) or not counts
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1
                       for v in counts)):
        raise ConfigError(f'{cfg.source}: field \'sampling.coarse_counts\': must be a list of '
                          f'integers >= 1 (one per axis), got {counts!r}')
    order = cfg.get('sampling.refine_order', [])
    if not isinstance(order, list) or not all(isinstance(o, str) for o in order):
        raise ConfigError(f'{cfg.source}: field \'sampling.refine_order\': must be a list of '
                          f'axis names, got {order!r}')
    deg = math.radians
    return PlannerSettings(
        sampler=cfg.get_str('sampling.method', base.sampler, choices=SAMPLERS),
        fine_step=cfg.get_float('sampling.fine_step', base.fine_step, lo=1e-4, hi=10.0),
        fine_step_angle=deg(cfg.get_float('sampling.fine_step_deg', 10.0, lo=0.01, hi=360.0)),
        coarse_counts=tuple(counts),
        refine_order=tuple(order),
        descent=cfg.get_str('sampling.descent', base.descent, choices=tuple(DESCENT_VARIANTS)),
        descent_step=cfg.get_float('sampling.descent_step', base.descent_step, lo=1e-4, hi=10.0),
        descent_step_angle=deg(cfg.get_float('sampling.descent_step_deg', 10.0, lo=0.01,
                                             hi=360.0)),
        descent_max_iter=cfg.get_int('sampling.descent_max_iter', base.descent_max_iter, lo=1,
                                     hi=10000),
        max_rfc=cfg.get_int('sampling.max_rfc', base.max_rfc, lo=1, hi=10_000_000),
        keep=cfg.get_str('sampling.keep', base.keep, choices=KEEP_MODES),
        random_seed=cfg.get_int('sampling.random_seed', base.random_seed, lo=0),
        random_max_samples=cfg.get_int('sampling.random_max_samples', base.random_max_samples,
                                       lo=1, hi=1_000_000),
        solver=cfg.get_str('search.solver', base.solver, choices=SOLVERS),
        time_limit=cfg.get_float('search.time_limit', base.time_limit, lo=0.01, hi=3600.0),
        guiding=cfg.get_bool('search.guiding', base.guiding),
        pruning=cfg.get_bool('search.pruning', base.pruning),
        forced_move=cfg.get_bool('search.forced_move', base.forced_move),
        bound=cfg.get_str('search.bound', base.bound, choices=BOUNDS),
        branching=cfg.get_str('search.branching', base.branching, choices=BRANCHINGS),
        confirm=cfg.get_str('search.confirm', base.confirm, choices=CONFIRM),
        confirm_rounds=cfg.get_int('search.confirm_rounds', base.confirm_rounds, lo=1, hi=20),
        confirm_collision=cfg.get_bool('search.confirm_collision', base.confirm_collision),
    )


def setup_planner(planner: Config, cell: Config, tool_speed: float,
                  settings: PlannerSettings | None = None) -> SetupPlanner:
    """A SetupPlanner from planner.yaml (its ``setup_planner.ros__parameters`` section or a
    plain mapping with space/sampling/search/cost), cell.yaml (robots, tool, grasp) and the
    process parameters' contact speed ``tool_speed`` (m/s, the cost model's v)."""
    space = setup_space_from_config(planner)
    settings = settings or settings_from_config(planner)
    cost = cost_model_from_config(planner, cell, tool_speed)
    cleaner = load_robot('cleaner', cell)
    fast = reachability_from_config(cleaner, cell, method='fast')
    exact = (reachability_from_config(cleaner, cell, method='exact', witness=fast)
             if settings.confirm == 'exact' else None)
    holder_ok = None
    if planner.get_bool('holder.check', True):
        holder = load_robot('holder', cell)
        grasp = make_transform(cell.get_vector('grasp.xyz', 3), cell.get_vector('grasp.rpy', 3))
        holder_ok = make_holder_check(holder, grasp,
                                      planner.get_int('holder.ik_seeds', 4, lo=0, hi=100))
    return SetupPlanner(space, cost, settings, fast, cleaner.T_world_base, exact, holder_ok)


def executor_settings_from_config(cfg: Config) -> ExecutorSettings:
    """ExecutorSettings from ``executor.*`` of the planner config (defaults: serial).

    Raises:
        ConfigError: a field is of the wrong type or out of range (names it).
    """
    base = ExecutorSettings()
    kind = cfg.get_str('executor.kind', base.kind, choices=EXECUTORS)
    scheduler = cfg.get_str('executor.scheduler', base.scheduler)
    if scheduler and kind != 'dask':
        raise ConfigError(f'{cfg.source}: field \'executor.scheduler\': {scheduler!r} is only '
                          f'used with executor.kind dask, not {kind!r}')
    if scheduler and '://' not in scheduler:
        raise ConfigError(f'{cfg.source}: field \'executor.scheduler\': {scheduler!r} is not '
                          'an address like tcp://host:8786')
    return ExecutorSettings(
        kind=kind,
        workers=cfg.get_int('executor.workers', base.workers, lo=0, hi=4096),
        scheduler=scheduler,
        min_unit=cfg.get_int('executor.min_unit', base.min_unit, lo=1, hi=1_000_000),
        unit_size=cfg.get_int('executor.unit_size', base.unit_size, lo=0, hi=1_000_000),
    )
