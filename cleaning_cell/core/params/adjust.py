"""Adjusting the operation parameters during the job (§X), ROS-free.

The job runs with a learned parameter file (learn_parameters' learned_process.yaml): its
``campaign`` section holds the campaign's experiments, on which the same GP as the campaign's is
refitted (core/params/campaign.py). After each pass the C_p observed over the pass's region is
compared with the GP's prediction at the pass's parameters: outside the band mean +- k sigma
(k = ``adjustment.band_sigma`` of the file, default 2; sigma includes the GP's noise, so the
band is the predictive interval of one observation) the pass becomes one more experiment
(phase ``job``) and the next pass's parameters are re-selected by the campaign's exploitation
rule (max EI among the candidates with P(C_p >= Y_th) >= P_th) within the campaign's bounds,
which were checked against the controller limits and the part's force limit when the space
was built (and are checked again here for the force limit of the job's own file). Inside the
band nothing changes.

A plain process.yaml (no ``campaign`` section) gives no adjuster: :func:`adjuster_from_config`
(the config layer,
cleaning_cell/settings/params.py) returns None and why (the report says adjustment is off).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from cleaning_cell.core.job.sequencer import pass_c_p  # noqa: F401 - the pass's C_p (§X)
from cleaning_cell.core.params.campaign import Campaign
from cleaning_cell.core.params.experiment import ExperimentResult
from cleaning_cell.core.params.space import ParameterSpaceError
from cleaning_cell.core.paths.oscillation import ProcessParameters

#: default band: observed C_p outside the predictive mean +- 2 sigma triggers a re-selection
DEFAULT_BAND_SIGMA = 2.0


@dataclass(frozen=True)
class AdjustSettings:
    """``band_sigma`` k of the band mean +- k sigma; ``enabled``."""

    band_sigma: float = DEFAULT_BAND_SIGMA
    enabled: bool = True


class ProcessAdjuster:
    """The job's parameter adjustment over a learned campaign.

    Args:
        campaign: the campaign (in memory) with its experiments; base: the job's process
            parameters (the learned file's, the starting point); settings: the band.
        source: where it came from (for the report).
    """

    def __init__(self, campaign: Campaign, base: ProcessParameters,
                 settings: AdjustSettings = AdjustSettings(), source: str = ''):
        self.campaign, self.settings, self.source = campaign, settings, source
        self.space = campaign.space
        self.base = base
        x = np.array([getattr(base, n) for n in self.space.names], float)
        if not self.space.contains(x):
            raise ParameterSpaceError(f'{source}: the file\'s process {self.space.values(x)} is '
                                      f'outside its campaign\'s bounds')
        self.x = x
        self.changes: list[dict] = []
        self.checks: list[dict] = []
        self.n_campaign = len(campaign.experiments)

    # ------------------------------------------------------------------ state
    def process(self) -> ProcessParameters:
        """The parameters the next pass runs with: the base with the current learned values."""
        return self.space.process(self.x)

    def state(self) -> dict:
        """JSON-able state (the job state keeps it: a resumed job goes on from it)."""
        return {'x': self.space.values(self.x), 'changes': self.changes,
                'checks': self.checks,
                'job_experiments': self.campaign.experiments[self.n_campaign:]}

    def restore(self, state: dict | None) -> None:
        if not state:
            return
        self.x = np.array([float(state['x'][n]) for n in self.space.names])
        self.changes = list(state.get('changes', []))
        self.checks = list(state.get('checks', []))
        self.campaign.experiments = (self.campaign.experiments[:self.n_campaign]
                                     + list(state.get('job_experiments', [])))

    def describe(self) -> str:
        s = self.campaign.settings
        return (f'on: GP of {self.n_campaign} campaign experiments ({self.source}); a pass '
                f'whose C_p falls outside the prediction\'s mean ± {self.settings.band_sigma:g} σ '
                f're-selects the next pass\'s {", ".join(self.space.names)} (max EI with '
                f'P(C_p ≥ {s.y_th:g}) ≥ {s.p_th:g}, within the campaign\'s bounds)')

    # ------------------------------------------------------------------ the method
    def predict(self, x: ArrayLike | None = None) -> tuple[float, float]:
        """GP mean and std of C_p at x (default the current parameters)."""
        gp, _ = self.campaign.fit()
        u = self.space.to_unit(self.x if x is None else np.asarray(x, float))
        m, sd = gp.predict(u[None])
        return float(m[0]), float(sd[0])

    def after_pass(self, label: str, observed_c_p: float, duration: float = 0.0,
                   a0: float = 0.0) -> dict:
        """Compare the pass's observed C_p with the prediction at the parameters it ran with;
        outside the band: record it as an experiment and re-select. Returns the check record
        (``changed``, and ``old`` / ``new`` parameter values when it changed)."""
        mean, std = self.predict()
        k = self.settings.band_sigma
        rec = {'pass': label, 'observed_c_p': float(observed_c_p), 'predicted_mean': mean,
               'predicted_std': std, 'band_sigma': k, 'x': self.space.values(self.x),
               'changed': False}
        if not np.isfinite(observed_c_p):
            rec['note'] = 'no stain seen in the pass\'s region before it: nothing to compare'
            self.checks.append(rec)
            return rec
        inside = abs(observed_c_p - mean) <= k * std
        rec['inside'] = bool(inside)
        if inside or not self.settings.enabled:
            self.checks.append(rec)
            return rec
        result = ExperimentResult(float(observed_c_p), 'succeeded', '', float(duration),
                                  float(a0), float(a0) * (1.0 - float(observed_c_p)))
        self.campaign.record(self.x, 'job', result, {'mean': mean, 'std': std,
                                                     'probability': None, 'ei': None,
                                                     'n_feasible': 0, 'n_candidates': 0,
                                                     'rule': f'job pass {label}'})
        x_new, pred = self.campaign.exploit_point()
        new_proc = self.space.process(x_new)      # in bounds (raises otherwise)
        limit = self.space.force_limit
        if new_proc.normal_force > limit:        # never: the space's hi is checked at build
            raise ParameterSpaceError(f'{self.source}: re-selected normal_force '
                                      f'{new_proc.normal_force:g} N over {limit:g} N')
        rec.update(changed=True, old=self.space.values(self.x), new=self.space.values(x_new),
                   new_predicted_mean=float(pred['mean']), new_predicted_std=float(pred['std']),
                   new_probability=float(pred['probability']), rule=pred['rule'])
        self.x = np.asarray(x_new, float)
        self.checks.append(rec)
        self.changes.append(rec)
        return rec
