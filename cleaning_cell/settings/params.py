"""The config layer of core/params: config/learning.yaml -> LearningConfig (the parameter space,
the campaign's settings, the stroke, the part)."""
from __future__ import annotations

from cleaning_cell.config import Config
from cleaning_cell.core.params.campaign import CampaignSettings, LearningConfig
from cleaning_cell.core.params.experiment import StrokeSpec
from cleaning_cell.core.params.space import ParameterSpace, ParameterSpaceError
from cleaning_cell.core.paths.oscillation import ProcessParameters


def learning_from_config(cfg: Config, base: ProcessParameters, section: str = 'learning',
                         **overrides: object) -> LearningConfig:
    """Parse ``section`` of a learning YAML (config/learning.yaml); ``overrides`` replace
    settings fields (n_explore, n_exploit, y_th, p_th, objective, seed, n_candidates).

    Raises:
        ParameterSpaceError: a bad field (named with its value).
    """
    sec = cfg.section(section)
    src = f'{cfg.source}: {section}'
    try:
        force_limit = sec.get_float('force_limit', lo=1e-6)
        kw = {k: sec.get(k) for k in ('n_explore', 'n_exploit', 'y_th', 'p_th', 'objective',
                                      'seed', 'n_candidates') if sec.has(k)}
    except Exception as exc:      # ConfigError names file and field
        raise ParameterSpaceError(str(exc)) from None
    kw.update({k: v for k, v in overrides.items() if v is not None})
    for k in ('y_th', 'p_th'):
        if k in kw and isinstance(kw[k], int) and not isinstance(kw[k], bool):
            kw[k] = float(kw[k])
    settings = CampaignSettings(**kw)
    space = ParameterSpace.from_mapping(sec.get('parameters', None), base, force_limit,
                                        f'{src}.parameters')
    st = sec.get('stroke', {}) or {}
    try:
        stroke = StrokeSpec(**{k: (tuple(v) if isinstance(v, list) else v)
                               for k, v in st.items()})
    except (TypeError, ValueError) as exc:
        raise ParameterSpaceError(f'{src}.stroke: {exc}') from None
    return LearningConfig(space, settings, stroke, str(sec.get('part', 'test_coupon')))

