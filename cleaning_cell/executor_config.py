"""The ``executor`` section of planner.yaml (where candidate setups are evaluated) read into
core values (core/setups/candidate_executor.ExecutorSettings), with errors naming file, field
and value. The config layer's side: core takes the values, never the file."""
from __future__ import annotations

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.setups.candidate_executor import EXECUTORS, ExecutorSettings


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
