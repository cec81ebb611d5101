"""The config layer of core/params: config/learning.yaml -> LearningConfig (the parameter space,
the campaign's settings, the stroke, the part); a learned process file -> the job's
ProcessAdjuster (§X)."""
from __future__ import annotations

from dataclasses import fields

import numpy as np

from cleaning_cell.config import Config
from cleaning_cell.core.params.adjust import DEFAULT_BAND_SIGMA, AdjustSettings, ProcessAdjuster
from cleaning_cell.core.params.campaign import Campaign, CampaignSettings, LearningConfig
from cleaning_cell.core.params.experiment import StrokeSpec
from cleaning_cell.core.params.space import ParameterSpace, ParameterSpaceError, ParamSpec
from cleaning_cell.core.paths.oscillation import ProcessParameters
from cleaning_cell.settings.paths import process_from_config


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


def adjuster_from_config(cfg: Config, band_sigma: float | None = None
                         ) -> tuple[ProcessAdjuster | None, str]:
    """(the adjuster, why) of a process file: None with the reason when it has no campaign
    (a plain process.yaml), adjustment is disabled, or the campaign has under two usable
    experiments.

    Raises:
        ParameterSpaceError: a malformed campaign section (the field named).
    """
    if not cfg.has('campaign'):
        return None, (f'off: {cfg.source} has no learned campaign (a plain process file): the '
                      f'passes run with its parameters unchanged')
    src = f'{cfg.source}: campaign'
    base = process_from_config(cfg)
    adj = cfg.get('adjustment', {}) or {}
    if not isinstance(adj, dict):
        raise ParameterSpaceError(f'{cfg.source}: adjustment must be a mapping, got {adj!r}')
    k = float(band_sigma if band_sigma else adj.get('band_sigma', DEFAULT_BAND_SIGMA))
    if not np.isfinite(k) or k <= 0:
        raise ParameterSpaceError(f'{cfg.source}: adjustment.band_sigma must be > 0, got {k!r}')
    enabled = bool(adj.get('enabled', True))
    if not enabled:
        return None, f'off: {cfg.source} adjustment.enabled is false'
    c = cfg.get('campaign')
    try:
        specs = [ParamSpec(str(d['name']), float(d['lo']), float(d['hi']),
                           tuple(d.get('tied', ()) or ()), str(d.get('scale', 'linear')))
                 for d in c['space']]
        force_limit = float(c['force_limit'])
        if cfg.has('part.force_limit'):
            force_limit = min(force_limit, cfg.get_float('part.force_limit', lo=0.0))
        settings = CampaignSettings(**{k2: v for k2, v in c['settings'].items()
                                       if k2 in {f.name for f in fields(CampaignSettings)}})
        exps = list(c['experiments'])
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterSpaceError(f'{src}: malformed ({exc!r})') from None
    space = ParameterSpace(specs, base, force_limit, f'{src}.space')
    camp = Campaign(None, space, settings)
    for j, e in enumerate(exps):
        try:
            x = [float(v) for v in e['x']]
            if len(x) != space.dim:
                raise ValueError(f'{len(x)} values for {space.dim} parameters')
            camp.experiments.append({'index': j, 'phase': 'campaign',
                                     'x': dict(zip(space.names, x, strict=True)),
                                     'c_p': float(e['c_p']), 'rate': float(e.get('rate', 0.0)),
                                     'outcome': str(e.get('outcome', 'succeeded'))})
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterSpaceError(f'{src}.experiments[{j}]: {exc}') from None
    if len(camp.data('c_p')[1]) < 2:
        return None, f'off: {src} has under two usable experiments (the GP needs two)'
    ad = ProcessAdjuster(camp, base, AdjustSettings(k, enabled), str(cfg.source))
    return ad, ad.describe()
