"""The job sequencer: the one closed loop of the cell (ARCHITECTURE §1), ROS-free.

observe -> plan setups -> per setup: the holder presents the part -> per pass: plan and execute
(with recovery) -> observe -> replan what remains -> ... until the stop criterion (the stained
area seen is at most ``stop_area_m2``, or every remaining patch is uncoverable) or the round or
time budget is spent. It talks to a :class:`JobCell` port (an in-process adapter over the sim
and core, or a DDS adapter over the nodes) and writes its state to a :class:`JobStore` after
every step, so a restarted coordinator goes on where it stopped (it re-observes first).

Decisions read only what the cell's sensors and planners report; ground truth, when an
``evaluate`` callable is given, is recorded beside them for the report and read by nothing
here.
"""
from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from cleaning_cell.files import atomic_write

STATE_SCHEMA = 'cleaning_cell/job_state'
STATE_VERSION = 1
#: how often one step is run again after the driver was lost under it
DRIVER_RETRIES = 3


def driver_lost(result: dict) -> bool:
    """A pass or command result the driver's loss (a crash, a restart) interrupted."""
    return result.get('outcome') == 'aborted' and 'driver lost' in str(result.get('reason', ''))


def pass_c_p(before: dict[int, int], after: dict[int, int], region: ArrayLike,
             areas: dict[int, float]) -> tuple[float, float]:
    """C_p of one pass: of the ``region`` triangles (ids) stained before it (``before``: id ->
    passes seen, > 0 stained), the area fraction whose passes needed went down (a pass removes
    a layer: the job's measure of what the campaign's stroke C_p measures on fresh paint).
    Returns (C_p, the region's stained area before, m^2); (nan, 0) when none was stained."""
    ids = [int(i) for i in np.asarray(region, np.int64).reshape(-1) if before.get(int(i), 0) > 0]
    a0 = sum(float(areas.get(i, 0.0)) for i in ids)
    if a0 <= 0.0:
        return float('nan'), 0.0
    done = sum(float(areas.get(i, 0.0)) for i in ids if after.get(i, 0) < before[i])
    return done / a0, a0


@dataclass
class Seen:
    """One observation as the sequencer needs it: stained triangles seen (ids, passes), their
    area (m^2), C_p against the previous observation, the part pose (4x4 as nested lists)."""

    n_stained: int
    stained_area_m2: float
    c_p: float
    T_world_part: list
    message: str = ''


@dataclass
class PlanSummary:
    """A setup plan: passes per setup (execution order), patches per setup, uncoverable
    patches, the plan's cost T (s), the planner's own summary line and time."""

    passes: list[int]
    patches: list[int]
    uncoverable: int = 0
    uncoverable_area_m2: float = 0.0
    cost_s: float = 0.0
    summary: str = ''
    planning_time: float = 0.0

    @property
    def n_setups(self) -> int:
        return len(self.passes)


class JobError(RuntimeError):
    """A step of the job failed in a way the job cannot go on from (the reason says which)."""


class JobCell(Protocol):
    """What the sequencer drives. Every method blocks until its step is done."""

    def park(self, request_id: str, view: int = 0) -> list[dict]:
        """Both arms to their observation poses (the holder to observation view ``view``); the
        commands' records. ``request_id``: the same id for the same step of the same job (a
        re-sent step is not done twice)."""

    def observe(self) -> Seen:
        """Capture, localise, segment, fuse with the earlier views. Raises JobError when the
        observation is refused."""

    def plan(self, executed: list[int]) -> PlanSummary:
        """Plan setups for what the last observation saw (``executed``: setups of this job
        already executed, most recent last, for the planner's setup cost)."""

    def present(self, setup_index: int, request_id: str) -> list[dict]:
        """The holder presents the part in setup ``setup_index`` of the current plan."""

    def run_pass(self, setup_index: int, pass_number: int, request_id: str) -> dict:
        """Plan and execute pass ``pass_number`` of a setup; a PassOutcome.as_dict()."""

    # optional: wait_driver(self) -> bool: block until the driver is back after its loss
    # (False: it did not come back in time); a cell without it is taken as always back
    # with a JobSequencer ``adjuster`` (§X, core/params/adjust.py) the cell also needs:
    # run_pass(..., process=dict) (this pass's process parameters), stain_map() -> ({id:
    # passes > 0}, {id: area m^2}) of the last observation, pass_region(setup, pass) -> ids


@dataclass
class JobSettings:
    """Job settings (node parameters of the coordinator, options of run_job).

    Attributes:
        part: the part's name (for the record).
        rounds: observe-plan-clean rounds before the final observation.
        stop_area_m2: stop when the stained area seen is at most this.
        time_budget_s: stop starting new passes after this many seconds (0 = none).
        views: observation views per observation (the holder shows the part to the camera in
            each; perception fuses them).
        process_file: the process parameter file the passes run with (for the record).
        process: its parameters (process.yaml keys; for the record and the report).
    """

    part: str = ''
    rounds: int = 3
    stop_area_m2: float = 0.0
    time_budget_s: float = 0.0
    views: int = 1
    process_file: str = ''
    process: dict = field(default_factory=dict)


class JobStore:
    """The job folder: ``state.json``, written atomically (temp file, fsync, rename)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.path = self.folder / 'state.json'

    def load(self) -> dict | None:
        """The saved state, or None when there is none. Raises JobError on a corrupt file."""
        if not self.path.is_file():
            return None
        try:
            state = json.loads(self.path.read_text())
        except (OSError, ValueError) as exc:
            raise JobError(f'{self.path}: not a readable job state: {exc}') from None
        if state.get('schema') != STATE_SCHEMA or state.get('version') != STATE_VERSION:
            raise JobError(f'{self.path}: schema {state.get("schema")!r} version '
                           f'{state.get("version")!r}; expected {STATE_SCHEMA!r} '
                           f'{STATE_VERSION}')
        return state

    def save(self, state: dict) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        data = json.dumps(state, indent=1, default=float).encode()
        atomic_write(self.path, lambda f: f.write(data))


def new_state(settings: JobSettings) -> dict:
    return {'schema': STATE_SCHEMA, 'version': STATE_VERSION, 'job_id': uuid.uuid4().hex[:8],
            'settings': asdict(settings),
            'phase': 'observe', 'round': 0, 'finished': False, 'end_reason': '',
            'observations': [], 'plans': [], 'passes': [], 'commands': [], 'todo': [],
            'current_setup': None, 'executed_setups': [], 'elapsed_s': 0.0, 'restarts': 0,
            'events': [], 'interrupted': []}


@dataclass
class JobSequencer:
    """Runs (or resumes) one job on a cell.

    Args:
        cell: the JobCell port.
        settings: JobSettings.
        store: where the state goes after every step (None: kept in memory only).
        on_status: called with a status dict at every step (phase, round, setup, pass, ...).
        evaluate: evaluation only: returns ground-truth figures recorded beside each
            observation (never read by a decision).
        log: a line of progress (default print).
    """

    cell: JobCell
    settings: JobSettings
    store: JobStore | None = None
    on_status: Callable[[dict], None] | None = None
    evaluate: Callable[[], dict] | None = None
    log: Callable[[str], None] = print
    adjuster: object | None = None
    adjustment_note: str = ''
    state: dict = field(default_factory=dict)
    _t0: float = 0.0
    _elapsed0: float = 0.0

    def run(self) -> dict:
        """Run the job to its end; returns the final state (``end_reason`` says why it ended;
        ``finished`` True when the stop criterion held)."""
        saved = self.store.load() if self.store is not None else None
        if saved is not None and saved.get('finished'):
            self.state = saved
            self.log(f'job already finished: {saved["end_reason"]}')
            return saved
        if saved is not None:
            self.state = saved
            self.state['restarts'] += 1
            self._event(f'resumed in phase {saved["phase"]!r}, round {saved["round"]}: '
                        f're-observing first')
            if self.state['phase'] == 'execute':
                self.state['resume_observe'] = True
        else:
            self.state = new_state(self.settings)
        if self.adjuster is not None:
            self.adjuster.restore(self.state.get('adjustment', {}).get('state'))
        self.state['adjustment'] = {
            'active': self.adjuster is not None,
            'note': self.adjustment_note or ('off: no learned campaign given'
                                             if self.adjuster is None else ''),
            'state': self.adjuster.state() if self.adjuster is not None else None}
        self._t0, self._elapsed0 = time.monotonic(), float(self.state['elapsed_s'])
        self._save()
        while not self.state['finished']:
            phase = self.state['phase']
            if phase == 'observe':
                self._observe()
            elif phase == 'plan':
                self._plan()
            elif phase == 'execute':
                if self.state.pop('resume_observe', False):
                    self._observe(resume=True)
                    continue
                self._execute()
            else:
                raise JobError(f'job state has an unknown phase {phase!r}')
        self._status()
        return self.state

    # ------------------------------------------------------------------ steps
    def _observe(self, resume: bool = False) -> None:
        st = self.state
        n_obs = len(st['observations'])
        views = []
        for v in range(max(1, self.settings.views)):
            self._status('parking')
            got = self._retried(lambda r, v=v: {'commands': self.cell.park(r, v)},
                                f'{st["job_id"]}-o{n_obs}-park{v}', f'park view {v}', 'parking')
            if got is None:
                return
            st['commands'] += [dict(c, round=st['round'], step=f'park view {v}')
                               for c in got['commands']]
            self._status('observing')
            try:
                seen = self.cell.observe()
            except JobError as exc:
                self._finish(f'observation refused (view {v}): {exc}', ok=False)
                return
            views.append({'view': v, 'n_stained': seen.n_stained, 'c_p': seen.c_p,
                          'message': seen.message})
        rec = asdict(seen)            # the last view's: the stain map fused over all views
        rec.update(round=st['round'], elapsed_s=self._elapsed(), resumed=resume, views=views)
        if self.evaluate is not None:
            rec['evaluation'] = self.evaluate()
        st['observations'].append(rec)
        self.log(f'observation (round {st["round"]}): {seen.n_stained} stained triangles seen, '
                 f'{seen.stained_area_m2 * 1e4:.2f} cm^2, C_p {seen.c_p:.4f}')
        if resume:
            st['phase'] = 'execute'
            self._save()
            return
        if seen.stained_area_m2 <= self.settings.stop_area_m2 or seen.n_stained == 0:
            self._finish(f'clean: {seen.stained_area_m2 * 1e4:.2f} cm^2 of stain seen '
                         f'(threshold {self.settings.stop_area_m2 * 1e4:.2f} cm^2)', ok=True)
            return
        if st['round'] >= self.settings.rounds:
            self._finish(f'round budget spent ({self.settings.rounds} rounds) with '
                         f'{seen.stained_area_m2 * 1e4:.2f} cm^2 of stain seen', ok=False)
            return
        if self._over_time():
            self._finish(f'time budget spent ({self.settings.time_budget_s:g} s)', ok=False)
            return
        st['phase'] = 'plan'
        self._save()

    def _plan(self) -> None:
        st = self.state
        self._status('planning')
        try:
            plan = self.cell.plan(list(st['executed_setups']))
        except JobError as exc:
            self._finish(f'planning failed: {exc}', ok=False)
            return
        rec = asdict(plan)
        rec['round'] = st['round']
        st['plans'].append(rec)
        self.log(f'plan (round {st["round"]}): {plan.summary} in {plan.planning_time:.1f} s')
        if plan.n_setups == 0:
            self._finish(f'every remaining patch is uncoverable ({plan.uncoverable} patches, '
                         f'{plan.uncoverable_area_m2 * 1e4:.2f} cm^2)', ok=False)
            return
        st['todo'] = [[k, i] for k in range(plan.n_setups)
                      for i in range(1, plan.passes[k] + 1)]
        st['current_setup'] = None
        st['phase'] = 'execute'
        self._save()

    def _execute(self) -> None:
        st = self.state
        plan = st['plans'][-1]
        while st['todo']:
            k, i = st['todo'][0]
            if self._over_time():
                self._finish(f'time budget spent ({self.settings.time_budget_s:g} s) with '
                             f'{len(st["todo"])} passes left', ok=False)
                return
            if st['current_setup'] != k:
                self._status('presenting', k, i)
                got = self._retried(lambda r, k=k: {'commands': self.cell.present(k, r)},
                                    f'{st["job_id"]}-r{st["round"]}-present{k}', f'present {k}',
                                    'presenting', k, i)
                if got is None:
                    return
                cmds = got['commands']
                st['commands'] += [dict(c, round=st['round'], step=f'present {k}')
                                   for c in cmds]
                bad = [c for c in cmds if c.get('outcome') != 'succeeded']
                if bad:
                    self._event(f'setup {k + 1}: the holder could not present the part: '
                                f'{bad[-1].get("reason")}; its passes are skipped this round')
                    st['todo'] = [t for t in st['todo'] if t[0] != k]
                    self._save()
                    continue
                st['current_setup'] = k
                st['executed_setups'].append(k)
                self._save()
            self._status('cleaning', k, i)
            if self.adjuster is None:
                out = self._retried(lambda r, k=k, i=i: self.cell.run_pass(k, i, r),
                                    f'{st["job_id"]}-r{st["round"]}-s{k}-p{i}',
                                    f'setup {k + 1} pass {i}', 'cleaning', k, i)
            else:
                process = self.adjuster.process().as_dict()
                before = self.cell.stain_map()
                out = self._retried(
                    lambda r, k=k, i=i, p=process: self.cell.run_pass(k, i, r, process=p),
                    f'{st["job_id"]}-r{st["round"]}-s{k}-p{i}', f'setup {k + 1} pass {i}',
                    'cleaning', k, i)
                if out is not None:
                    out = dict(out, process=process)
            if out is None:
                return
            out = dict(out, round=st['round'], elapsed_s=self._elapsed())
            st['passes'].append(out)
            st['todo'].pop(0)
            self.log(f'  setup {k + 1}/{len(plan["passes"])} pass {i}: {out.get("outcome")}'
                     f' ({out.get("contact_time", 0.0):.1f} s contact)'
                     + (f': {out.get("reason")}' if out.get('reason') else ''))
            self._save()
            if out.get('outcome') == 'aborted' and 'cancel' in str(out.get('reason', '')):
                self._finish(f'aborted: {out.get("reason")}', ok=False)
                return
            if self.adjuster is not None and out.get('outcome') in ('succeeded', 'partial'):
                if not self._check_pass(k, i, out, before):
                    return
        st['round'] += 1
        st['phase'] = 'observe'
        self._save()

    def _check_pass(self, k: int, i: int, out: dict, before) -> bool:
        """§X: observe after the pass, its C_p over the pass's region against the GP's
        prediction; outside the band the adjuster re-selects the next pass's parameters. The
        holder then presents the setup again. False: the job finished (a step failed)."""
        st = self.state
        label = f'round {st["round"]} setup {k + 1} pass {i}'
        self._status('checking the pass', k, i)
        got = self._retried(lambda r: {'commands': self.cell.park(r, 0)},
                            f'{st["job_id"]}-r{st["round"]}-s{k}-p{i}-check',
                            f'park to check {label}', 'checking the pass', k, i)
        if got is None:
            return False
        st['commands'] += [dict(c, round=st['round'], step=f'park to check {label}')
                           for c in got['commands']]
        st['current_setup'] = None          # the next pass presents its setup again
        try:
            seen = self.cell.observe()
        except JobError as exc:
            self._finish(f'observation after {label} refused: {exc}', ok=False)
            return False
        after = self.cell.stain_map()
        region = self.cell.pass_region(k, i)
        c_p, a0 = pass_c_p(before[0], after[0], region, before[1])
        rec = self.adjuster.after_pass(label, c_p, float(out.get('contact_time', 0.0)), a0)
        rec.update(round=st['round'], setup_index=k, pass_number=i,
                   region_triangles=int(len(region)), n_stained_seen=seen.n_stained,
                   elapsed_s=self._elapsed())
        st['adjustment']['state'] = self.adjuster.state()
        if rec.get('changed'):
            old = ', '.join(f'{n} {v:.4g}' for n, v in rec['old'].items())
            new = ', '.join(f'{n} {v:.4g}' for n, v in rec['new'].items())
            self._event(f'{label}: C_p {c_p:.3f} outside the prediction '
                        f'{rec["predicted_mean"]:.3f} ± {rec["band_sigma"]:g}×'
                        f'{rec["predicted_std"]:.3f}: parameters {old} -> {new}')
        else:
            self.log(f'  {label}: C_p {c_p:.3f}, predicted {rec["predicted_mean"]:.3f} ± '
                     f'{rec["predicted_std"]:.3f}: kept')
        self._save()
        return True

    def _retried(self, step: Callable[[str], dict], base: str, what: str, phase: str,
                 k: int | None = None, i: int | None = None) -> dict | None:
        """``step(request_id)``, run again (request id ``<base>-retry<n>``) once the driver is
        back when the driver's loss interrupted it; each interrupted attempt goes to
        ``state['interrupted']`` (a pass's never to ``state['passes']``), so the step is done
        exactly once, also by a coordinator resumed in the middle of the retries. None: the
        driver did not come back (the job is finished then)."""
        st = self.state
        cut = st.setdefault('interrupted', [])
        while True:
            n = sum(1 for c in cut if c.get('base') == base)
            rid = base if n == 0 else f'{base}-retry{n}'
            out = step(rid)
            lost = ([c for c in out['commands'] if driver_lost(c)] if 'outcome' not in out
                    else [out] if driver_lost(out) else [])
            if not lost:
                return out
            rec = {k2: v for k2, v in out.items() if k2 != 'commands'}
            cut.append(dict(rec, step=what, round=st['round'], base=base, request_id=rid,
                            reason=str(lost[0].get('reason', '')), elapsed_s=self._elapsed(),
                            commands=out.get('commands', [])))
            self._event(f'{what}: interrupted ({lost[0].get("reason")}); run again when the '
                        f'driver is back')
            self._save()
            self._status('waiting for the driver', k, i)
            wait = getattr(self.cell, 'wait_driver', None)
            if n + 1 > DRIVER_RETRIES or (wait is not None and not wait()):
                self._finish(f'{what}: the driver was lost and did not come back '
                             f'({n + 1} attempts)', ok=False)
                return None
            self._status(phase, k, i)

    # ------------------------------------------------------------------ helpers
    def _elapsed(self) -> float:
        return self._elapsed0 + time.monotonic() - self._t0

    def _over_time(self) -> bool:
        b = self.settings.time_budget_s
        return b > 0 and self._elapsed() > b

    def _finish(self, reason: str, ok: bool) -> None:
        st = self.state
        st['finished'], st['clean'], st['end_reason'] = True, ok, reason
        st['phase'] = 'done'
        self.log(f'job ends: {reason}')
        self._save()

    def _event(self, text: str) -> None:
        self.state['events'].append({'elapsed_s': self._elapsed() if self._t0 else 0.0,
                                     'text': text})
        self.log(text)

    def _save(self) -> None:
        self.state['elapsed_s'] = self._elapsed() if self._t0 else self.state['elapsed_s']
        if self.store is not None:
            self.store.save(self.state)

    def estimate_left(self) -> float:
        """Seconds left, estimated: this job's mean wall time per pass x the passes left in
        this round (0 before the first pass)."""
        st = self.state
        done = st['passes']
        if not done:
            return 0.0
        per = self._elapsed() / max(len(done), 1)
        return per * len(st['todo'])

    def _status(self, phase: str | None = None, k: int | None = None, i: int | None = None
                ) -> None:
        if self.on_status is None:
            return
        st = self.state
        plan = st['plans'][-1] if st['plans'] and st['phase'] == 'execute' else None
        seen = st['observations'][-1] if st['observations'] else None
        self.on_status({
            'phase': phase or st['phase'], 'round': st['round'],
            'rounds': self.settings.rounds,
            'setup': f'{k + 1}/{len(plan["passes"])}' if plan and k is not None else '',
            'pass': i if i is not None else 0,
            'passes_left': len(st['todo']),
            'stained_area_seen_m2': seen['stained_area_m2'] if seen else -1.0,
            'elapsed_s': round(self._elapsed(), 2),
            'estimate_left_s': round(self.estimate_left(), 1),
            'end_reason': st['end_reason']})
