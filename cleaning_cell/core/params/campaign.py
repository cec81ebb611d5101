"""A parameter-learning campaign (§VIII): its settings, every experiment, the next point to try,
and the file it lives in (written atomically after every experiment, so a stopped campaign
resumes where it stopped and an error in the middle keeps what was measured).

The experiments themselves are run by a :class:`ExperimentRunner` (a port): the learn_parameters
tool over DDS against any driver, or an in-process sim cell.
"""
from __future__ import annotations

import datetime
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.core.params.experiment import ExperimentResult, StrokeSpec
from cleaning_cell.core.params.gp import (
    PerformanceGP,
    candidate_set,
    latin_hypercube,
    select_next,
)
from cleaning_cell.core.params.space import ParameterSpace, ParameterSpaceError
from cleaning_cell.core.paths.oscillation import ProcessParameters
from cleaning_cell.files import atomic_write

SCHEMA = 'cleaning_cell/param_campaign'
VERSION = 1
OBJECTIVES = ('c_p', 'rate')
DEFAULT_STROKE = StrokeSpec()


class CampaignError(RuntimeError):
    """A campaign file that cannot be used (the message names the file and the problem)."""


@dataclass(frozen=True)
class CampaignSettings:
    """n_explore LHS experiments, then n_exploit (the paper's N) chosen by the GP; Y_th, P_th;
    the objective ('c_p', or 'rate': stained area cleaned per second of stroke, m^2/s); the
    seed of every random choice; the size of the candidate set."""

    n_explore: int = 8
    n_exploit: int = 10
    y_th: float = 0.60
    p_th: float = 0.10
    objective: str = 'c_p'
    seed: int = 1
    n_candidates: int = 4000

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ParameterSpaceError(f'learning.{name}: {why}, got {getattr(self, name)!r}')

        if not isinstance(self.n_explore, int) or self.n_explore < 2:
            bad('n_explore', 'an integer >= 2 (the GP needs two points)')
        if not isinstance(self.n_exploit, int) or self.n_exploit < 0:
            bad('n_exploit', 'an integer >= 0')
        if not 0.0 < self.y_th <= 1.0:
            bad('y_th', 'in (0, 1]')
        if not 0.0 < self.p_th < 1.0:
            bad('p_th', 'in (0, 1)')
        if self.objective not in OBJECTIVES:
            bad('objective', f'one of {list(OBJECTIVES)}')
        if not isinstance(self.seed, int) or self.seed < 0:
            bad('seed', 'an integer >= 0')
        if not isinstance(self.n_candidates, int) or self.n_candidates < 16:
            bad('n_candidates', 'an integer >= 16')

    @property
    def n_total(self) -> int:
        return self.n_explore + self.n_exploit


@dataclass(frozen=True)
class LearningConfig:
    """Everything of config/learning.yaml: the space, the settings, the stroke, the part."""

    space: ParameterSpace
    settings: CampaignSettings
    stroke: StrokeSpec
    part: str


class ExperimentRunner(Protocol):
    """Runs one experiment with the given process parameters on a freshly painted coupon."""

    def run(self, process: ProcessParameters) -> ExperimentResult: ...


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')


class Campaign:
    """The experiments of one campaign and the rule that picks the next one.

    Args:
        path: the campaign file (JSON); None keeps it in memory (benchmarks).
        space, settings, stroke: what is learned and how.
    """

    def __init__(self, path: str | os.PathLike | None, space: ParameterSpace,
                 settings: CampaignSettings, stroke: StrokeSpec = DEFAULT_STROKE,
                 part: str = 'test_coupon'):
        self.path = Path(path) if path is not None else None
        self.space, self.settings, self.stroke, self.part = space, settings, stroke, part
        self.experiments: list[dict] = []
        self.created = _now()
        self._lhs = latin_hypercube(settings.n_explore, space.dim, settings.seed)

    # ------------------------------------------------------------------ file
    def header(self) -> dict:
        s = asdict(self.settings)
        s.pop('n_exploit')     # may grow on resume
        return {'settings': s, 'space': self.space.describe(),
                'base_process': self.space.base.as_dict(), 'stroke': asdict(self.stroke),
                'part': self.part}

    @classmethod
    def open(cls, path: str | os.PathLike, space: ParameterSpace, settings: CampaignSettings,
             stroke: StrokeSpec = DEFAULT_STROKE, part: str = 'test_coupon') -> Campaign:
        """A new campaign at ``path``, or the one saved there (resumed).

        Raises:
            CampaignError: the file is unreadable, not a campaign, or of other settings
                (the first differing field is named).
        """
        c = cls(path, space, settings, stroke, part)
        p = Path(path)
        if not p.exists():
            return c
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise CampaignError(f'campaign file {p}: not readable JSON ({exc})') from None
        if not isinstance(data, dict) or data.get('schema') != SCHEMA:
            raise CampaignError(f'campaign file {p}: not a {SCHEMA} file')
        if data.get('version') != VERSION:
            raise CampaignError(f'campaign file {p}: version {data.get("version")!r}, this '
                                f'tool reads {VERSION}')
        want = json.loads(json.dumps(c.header()))
        for key, value in want.items():
            if data.get(key) != value:
                raise CampaignError(
                    f'campaign file {p}: its {key!r} is {data.get(key)!r}, this campaign\'s is '
                    f'{value!r}; use another campaign file (or the same settings) to resume')
        exps = data.get('experiments')
        if not isinstance(exps, list):
            raise CampaignError(f'campaign file {p}: no experiments list')
        for k, e in enumerate(exps):
            if not isinstance(e, dict) or not {'x', 'c_p', 'phase'} <= set(e):
                raise CampaignError(f'campaign file {p}: experiment {k} is incomplete')
        c.experiments = exps
        c.created = str(data.get('created', c.created))
        return c

    def save(self) -> None:
        """Write the campaign file atomically (no-op without a path)."""
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        doc = {'schema': SCHEMA, 'version': VERSION, 'created': self.created,
               'updated': _now(), **self.header(), 'n_exploit': self.settings.n_exploit,
               'experiments': self.experiments}
        text = json.dumps(doc, indent=1).encode()
        atomic_write(self.path, lambda f: f.write(text))

    # ------------------------------------------------------------------ data
    def count(self, phase: str) -> int:
        return sum(1 for e in self.experiments if e['phase'] == phase)

    @property
    def done(self) -> bool:
        return (self.count('explore') >= self.settings.n_explore
                and self.count('exploit') >= self.settings.n_exploit)

    def data(self, objective: str | None = None) -> tuple[NDArray[np.float64],
                                                           NDArray[np.float64]]:
        """(U (n, d) unit-cube inputs, y (n,)) of the experiments (C_p, or the objective);
        a stroke the driver refused before moving tells nothing of the parameters: left out."""
        key = objective or 'c_p'
        used = [e for e in self.experiments if e.get('outcome') != 'refused']
        X = np.array([[e['x'][n] for n in self.space.names] for e in used],
                     float).reshape(-1, self.space.dim)
        y = np.array([float(e[key]) for e in used], float)
        return self.space.to_unit(X), y

    def fit(self) -> tuple[PerformanceGP, PerformanceGP | None]:
        """The GPs of C_p and (for objective 'rate') of the rate, fitted on every experiment."""
        U, y = self.data('c_p')
        seed = self.settings.seed
        gp = PerformanceGP(self.space.dim, seed).fit(U, y)
        if self.settings.objective == 'c_p':
            return gp, None
        _, r = self.data('rate')
        return gp, PerformanceGP(self.space.dim, seed + 1).fit(U, r)

    # ------------------------------------------------------------------ the method
    def next_point(self) -> tuple[NDArray[np.float64], str, dict | None] | None:
        """(x (d,), phase, prediction) of the next experiment, None when the campaign is done.

        Deterministic given the experiments so far: the k-th point of the seeded Latin
        hypercube while exploring, then the GP's choice (gp.select_next) over a candidate set
        seeded by the seed and the experiment count."""
        s = self.settings
        k = self.count('explore')
        if k < s.n_explore:
            return self.space.from_unit(self._lhs[k]), 'explore', None
        if self.count('exploit') >= s.n_exploit:
            return None
        x, pred = self.exploit_point()
        return x, 'exploit', pred

    def exploit_point(self) -> tuple[NDArray[np.float64], dict]:
        """(x (d,), prediction) the exploitation rule (gp.select_next) chooses given every
        experiment so far (also the job's re-selection during adjustment, §X)."""
        s = self.settings
        gp, gp_obj = self.fit()
        U, y = self.data('c_p')
        order = np.argsort(-y)[:3]
        cands = candidate_set(s.n_candidates, self.space.dim,
                              s.seed * 100003 + len(self.experiments), around=U[order])
        model = gp_obj or gp
        best = float(model.predict(U)[0].max())
        sel = select_next(gp, cands, s.y_th, s.p_th, best, gp_obj)
        pred = {'mean': sel.mean, 'std': sel.std, 'probability': sel.probability,
                'ei': sel.ei, 'n_feasible': sel.n_feasible, 'n_candidates': sel.n_candidates,
                'rule': sel.rule}
        return self.space.from_unit(sel.u), pred

    def record(self, x: NDArray[np.float64], phase: str, result: ExperimentResult,
               prediction: dict | None = None) -> dict:
        """Append one experiment and save the file. Returns the record."""
        e = {'index': len(self.experiments), 'phase': phase, 'x': self.space.values(x),
             'process': self.space.process(x).as_dict(), 'c_p': float(result.c_p),
             'rate': float(result.rate), 'outcome': result.outcome, 'reason': result.reason,
             'duration': float(result.duration), 'a0': float(result.a0),
             'a1': float(result.a1), 'prediction': prediction, 'extra': result.extra,
             'time': _now()}
        self.experiments.append(e)
        self.save()
        return e

    def step(self, runner: ExperimentRunner) -> dict | None:
        """Run the next experiment with ``runner`` and record it; None when done. An
        exception of the runner propagates; the file keeps every experiment before it."""
        nxt = self.next_point()
        if nxt is None:
            return None
        x, phase, pred = nxt
        result = runner.run(self.space.process(x))
        return self.record(x, phase, result, pred)

    def run(self, runner: ExperimentRunner, log=None) -> None:
        """Run until done (see :meth:`step`); ``log(record)`` after each experiment."""
        while True:
            e = self.step(runner)
            if e is None:
                return
            if log is not None:
                log(e)

    # ------------------------------------------------------------------ the result
    def learned(self) -> dict:
        """The learned parameters: of the experiments whose stroke succeeded, the one with the
        highest GP posterior mean of the objective (the mean smooths the run-to-run noise, and
        the point was tried on the cell). Returns {x, process, predicted, observed, index}.

        Raises:
            CampaignError: no successful experiment yet.
        """
        ok = [i for i, e in enumerate(self.experiments) if e.get('outcome') == 'succeeded']
        if not ok:
            raise CampaignError('no successful experiment in the campaign: nothing learned')
        X = np.array([[self.experiments[i]['x'][n] for n in self.space.names] for i in ok],
                     float)
        U = self.space.to_unit(X)
        if len(self.data('c_p')[1]) >= 2:
            gp, gp_obj = self.fit()
            model = gp_obj or gp
            mean, _ = model.predict(U)
            mu_cp, sd_cp = gp.predict(U)
        else:
            key = 'c_p' if self.settings.objective == 'c_p' else 'rate'
            mean = np.array([self.experiments[i][key] for i in ok], float)
            mu_cp = np.array([self.experiments[i]['c_p'] for i in ok], float)
            sd_cp = np.zeros(len(ok))
        j = int(np.argmax(mean))
        e = self.experiments[ok[j]]
        x = np.array([e['x'][n] for n in self.space.names])
        return {'index': ok[j], 'x': self.space.values(x),
                'process': self.space.process(x).as_dict(),
                'predicted_c_p': float(mu_cp[j]), 'predicted_c_p_std': float(sd_cp[j]),
                'predicted_objective': float(mean[j]), 'observed_c_p': float(e['c_p']),
                'objective': self.settings.objective}
