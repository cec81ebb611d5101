"""The one executor of a pass plan (§VI): runs a PassPlan's motions on the arms port in order,
each free move checked along its interpolation and planned around obstacles when its straight
line is not clear; when a motion fails it backs the tool out along its axis, and the pass goes
on with a fresh approach to the next contact segment. The sim job, the trajectory generator
node and the tests all execute passes with this class.

Joint arrays (7,) rad; poses (4, 4) in world, metres; times s.
"""
from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.core.geometry.transforms import apply, invert
from cleaning_cell.core.job.ports import Arms, CommandResult, FreeMotion, FreeMotions
from cleaning_cell.core.paths.joint_path import PathIk, retime_start, time_path
from cleaning_cell.core.paths.pass_planner import LIFT_MARGIN, Motion, PassPlan, PassPlanner

#: how a command result the driver's loss ended starts: the pass stops there (nothing else is
#: tried on a driver that is gone; the coordinator runs the pass again when it is back)
DRIVER_LOST = 'driver lost'
COMMANDS = {'holder': 'holder/joint_trajectory', 'cleaner': 'cleaner/joint_trajectory',
            'contact': 'cleaner/contact_path'}


def stop_category(reason: str) -> str:
    """The kind of a stopped motion, for counting: collision | joint_limit | velocity | force
    | refused | stopped | timeout | other."""
    r = reason.lower()
    for key, words in (('stopped', ('stopped by', 'cancel')), ('timeout', ('no driver/result',
                       'timed out', 'not available')), ('collision', ('collision', 'touches')),
                       ('joint_limit', ('joint limit',)), ('velocity', ('velocity limit',)),
                       ('force', ('force',)), ('refused', ('refused',))):
        if any(w in r for w in words):
            return key
    return 'other'


@dataclass
class CommandRecord:
    """One command the executor sent and its result (the report's command log)."""

    kind: str                 # holder | park | approach | contact | transit | retreat | escape
    command: str              # topic
    outcome: str
    reason: str = ''
    duration: float = 0.0
    peak_force: float = 0.0
    method: str = ''          # free moves: straight | the planner that found it
    planning_time: float = 0.0
    contact_time: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class PassOutcome:
    """What executing one pass did: outcome 'succeeded' (every motion succeeded) | 'partial'
    (some motion failed and was recovered from) | 'aborted' (stopped on request, stuck, or
    the driver lost: reason ``driver lost: ...``)."""

    setup_index: int
    pass_number: int
    outcome: str
    reason: str = ''
    commands: list[CommandRecord] = field(default_factory=list)
    contact_time: float = 0.0
    peak_force: float = 0.0
    duration: float = 0.0
    free_planning_time: float = 0.0
    #: the tool paths of the contact segments that ran to their end, each (N, 3) m in the part
    #: frame (the commanded TCP positions): what the tool swept, for the stain memory of
    #: triangles the camera does not see next time (not in :meth:`as_dict`)
    swept_paths: list[NDArray[np.float64]] = field(default_factory=list)

    @property
    def stops(self) -> dict[str, int]:
        """Stopped motions counted by :func:`stop_category`."""
        return dict(Counter(stop_category(c.reason) for c in self.commands
                            if c.outcome != 'succeeded'))

    def as_dict(self) -> dict:
        d = asdict(replace(self, swept_paths=[]))
        del d['swept_paths']
        d['stops'] = self.stops
        return d


class StraightMotions:
    """FreeMotions without a collision model: every path is taken as clear, moves are straight
    in joint space at the given joint speeds (rad/s, (7,) per arm)."""

    def __init__(self, speeds: dict[str, NDArray[np.float64]]):
        self.speeds = {a: np.asarray(v, float) for a, v in speeds.items()}

    def path_valid(self, arm: str, q: NDArray, q_other: NDArray,
                   tool_contact_first: float = 0.0) -> tuple[bool, int, str]:
        return True, -1, ''

    def plan(self, arm: str, q_from: NDArray, q_to: NDArray, q_other: NDArray,
             tool_contact_first: float = 0.0) -> FreeMotion:
        q = np.vstack([q_from, q_to])
        return FreeMotion(True, time_path(q, None, np.inf, self.speeds[arm], min_dt=0.3), q)

    def set_grasp(self, T_flange_part: NDArray) -> None:
        pass


class PassExecutor:
    """Executes pass plans, setup changes and parking on an :class:`Arms` port.

    Args:
        arms: the driver port.
        planner: the PassPlanner the plans came from (re-approaches, IK, the cleaner model).
        motions: collision-checked free motions (default: straight, unchecked).
        homes: {'holder': (7,), 'cleaner': (7,)} the observation / parking configurations.
        cancelled: returns True when the caller wants the pass stopped (checked between
            commands; the running command is stopped through ``arms.stop()`` by the caller).
    """

    def __init__(self, arms: Arms, planner: PassPlanner, motions: FreeMotions | None = None,
                 homes: dict[str, NDArray] | None = None,
                 holder_speed: NDArray | None = None,
                 cancelled: Callable[[], bool] = lambda: False):
        self.arms = arms
        self.planner = planner
        s = planner.settings
        self.joint_speed = {'cleaner': s.joint_speed,
                            'holder': (np.asarray(holder_speed, float) if holder_speed is not None
                                       else s.joint_speed)}
        self.motions = motions if motions is not None else StraightMotions(self.joint_speed)
        self.homes = homes or {'cleaner': planner.cleaner.home,
                               'holder': (planner.holder.home if planner.holder is not None
                                          else np.zeros(7))}
        self.cancelled = cancelled
        # the lifts in and out of contact (clearance along the tool axis) may use the joint
        # range up to LIFT_MARGIN: the contact itself keeps the planner's margin
        self._lift_ik = PathIk(planner.cleaner, replace(s.track, limit_margin=LIFT_MARGIN))

    # ------------------------------------------------------------------ building blocks
    def _send_free(self, arm: str, kind: str, q: NDArray, times: NDArray, log: list,
                   method: str = 'straight', planning_time: float = 0.0) -> CommandResult:
        """Send the joint path q (K, 7) (q[0] = where the arm stands) timed ``times`` (K,);
        a path that goes nowhere sends nothing."""
        if len(q) < 2 or np.abs(np.asarray(q[1:]) - q[0]).max() < 1e-6:
            return CommandResult('succeeded', 'already there')
        res = self.arms.move_joints(arm, np.asarray(times[1:], float), np.asarray(q[1:], float))
        log.append(CommandRecord(kind, COMMANDS[arm], res.outcome, res.reason, res.duration,
                                 res.peak_force, method, planning_time))
        return res

    def free_move(self, arm: str, kind: str, q_goal: NDArray, log: list,
                  via: NDArray | None = None, via_times: NDArray | None = None,
                  tool_contact_first: float = 0.0) -> CommandResult:
        """Move ``arm`` from where it stands to q_goal: along ``via`` (K, 7) (a planned path
        whose first point is replaced by the arm's position, timed ``via_times`` (K,)) when that
        path is clear, else along a planned collision-free motion to q_goal."""
        other = 'holder' if arm == 'cleaner' else 'cleaner'
        q_now = self.arms.joint_positions(arm)
        q_other = self.arms.joint_positions(other)
        if via is not None and len(via) >= 2:
            Q = np.vstack([q_now, via[1:]])
            ok, _, _ = self.motions.path_valid(arm, Q, q_other, tool_contact_first)
            if ok:
                t = np.concatenate([[0.0], retime_start(q_now, via, via_times,
                                                        self.joint_speed[arm])])
                return self._send_free(arm, kind, Q, t, log)
        plan = self.motions.plan(arm, q_now, np.asarray(q_goal, float), q_other,
                                 tool_contact_first)
        if not plan.ok:
            log.append(CommandRecord(kind, COMMANDS[arm], 'refused',
                                     f'no collision-free motion: {plan.reason}', 0.0, 0.0,
                                     plan.method, plan.planning_time))
            return CommandResult('refused', f'no collision-free motion: {plan.reason}')
        return self._send_free(arm, kind, plan.q, plan.times, log, plan.method,
                               plan.planning_time)

    def escape(self, log: list) -> CommandResult:
        """Back the tool out along its axis by the clearance (a motion that may start in
        contact and leaves it)."""
        p, s = self.planner, self.planner.settings
        q_now = self.arms.joint_positions('cleaner')
        T = p.cleaner.fk_world(q_now)
        T[:3, 3] -= s.clearance * T[:3, 2]
        q_up, perr, aerr, ok = self._lift_ik.solve(invert(p.cleaner.T_world_base) @ T, q_now,
                                                   iterations=200)
        ok = ok or (perr < 2e-3 and aerr < np.radians(2.0))    # backing out: near is enough
        if not ok:
            log.append(CommandRecord('escape', COMMANDS['cleaner'], 'refused',
                                     'no IK solution for backing out along the tool axis'))
            return CommandResult('refused', 'no IK for the escape')
        Q = np.vstack([q_now, q_up])
        points = np.vstack([T[:3, 3] + s.clearance * T[:3, 2], T[:3, 3]])
        t = time_path(Q, points, s.approach_speed, self.joint_speed['cleaner'], min_dt=0.1)
        # straight out along the axis, unchecked here: the motion starts in contact, and the
        # driver accepts it while the contact clears (a real arm backs away the same way)
        return self._send_free('cleaner', 'escape', Q, t, log)

    def recover(self, log: list) -> bool:
        """After a motion that started and failed: back out along the tool axis, else rise in
        world z, else a planned move home, else straight home (the driver accepts a motion that
        starts in contact while the contact clears, and stops it if it deepens). False: the arm
        is stuck (none of them worked)."""
        if self.escape(log).ok:
            return True
        if self._lift_world(log).ok:
            return True
        home = self.free_move('cleaner', 'recovery', self.homes['cleaner'], log,
                              tool_contact_first=0.05)
        if home.ok:
            return True
        q = np.vstack([self.arms.joint_positions('cleaner'), self.homes['cleaner']])
        t = time_path(q, None, np.inf, self.joint_speed['cleaner'] * 0.5, min_dt=0.5)
        return self._send_free('cleaner', 'recovery', q, t, log).ok

    def _lift_world(self, log: list, height: float = 0.05) -> CommandResult:
        """Raise the tool ``height`` m in world z, orientation kept (out of a table or arm
        contact below the wrist)."""
        p = self.planner
        q_now = self.arms.joint_positions('cleaner')
        T = p.cleaner.fk_world(q_now)
        T[2, 3] += height
        q_up, perr, aerr, ok = self._lift_ik.solve(invert(p.cleaner.T_world_base) @ T, q_now,
                                                   iterations=200)
        if not (ok or (perr < 2e-3 and aerr < np.radians(2.0))):
            log.append(CommandRecord('recovery', COMMANDS['cleaner'], 'refused',
                                     'no IK solution for rising in world z'))
            return CommandResult('refused', 'no IK for the rise')
        Q = np.vstack([q_now, q_up])
        t = time_path(Q, np.vstack([T[:3, 3] - [0, 0, height], T[:3, 3]]),
                      self.planner.settings.approach_speed, self.joint_speed['cleaner'],
                      min_dt=0.1)
        return self._send_free('cleaner', 'recovery', Q, t, log)

    # ------------------------------------------------------------------ public
    def park(self, log: list | None = None, holder_view: NDArray | None = None
             ) -> list[CommandRecord]:
        """Both arms to their observation configurations: the cleaner home first (clear of the
        part), then the holder to ``holder_view`` (7,) (default its home)."""
        log = [] if log is None else log
        targets = {'cleaner': self.homes['cleaner'],
                   'holder': self.homes['holder'] if holder_view is None
                   else np.asarray(holder_view, float)}
        for arm in ('cleaner', 'holder'):
            q_now = self.arms.joint_positions(arm)
            if np.abs(q_now - targets[arm]).max() > 1e-3:
                self.free_move(arm, 'park', targets[arm], log)
        return log

    def present(self, q_holder: NDArray, log: list | None = None,
                tolerance: float = 0.01) -> list[CommandRecord]:
        """A setup change: the cleaner waits at its home, the holder moves the part to
        q_holder (7,) along a collision-free motion. Nothing moves when the holder is there."""
        log = [] if log is None else log
        if np.abs(self.arms.joint_positions('holder') - q_holder).max() <= tolerance:
            return log
        if np.abs(self.arms.joint_positions('cleaner') - self.homes['cleaner']).max() > 1e-3:
            self.free_move('cleaner', 'park', self.homes['cleaner'], log)
        self.free_move('holder', 'holder', np.asarray(q_holder, float), log)
        return log

    def run(self, plan: PassPlan, process: object) -> PassOutcome:
        """Execute a pass plan: per contact segment, a free move to the pose ``clearance``
        above its start (the plan's approach or transit when that path is clear, else a planned
        motion), the contact path (the driver goes in and out along the tool axis), and at the
        end a move home. A motion that fails is recorded; when it had started (aborted) the
        tool backs out along its axis; the next segment is approached from where the arm is."""
        t0 = time.monotonic()
        if not plan.contacts:            # nothing to execute: refused, nothing moves
            return PassOutcome(plan.setup_index, plan.pass_number, 'refused',
                               'no patch of the pass is reachable: ' + '; '.join(plan.notes))
        log: list[CommandRecord] = []
        lost = False                     # the arm is not where the plan expects it
        after_contact = False            # the arm may still touch the part (lift-off)
        contact_time = peak = 0.0
        aborted = ''
        lead: Motion | None = None
        swept: list[NDArray[np.float64]] = []
        for m in plan.motions:
            if m.kind != 'contact':
                lead = m
                continue
            if self.cancelled():
                aborted = 'cancelled'
                break
            q_pre, first = self._pre_contact(m, None if lead is None else lead.q[-1])
            if q_pre is None:
                log.append(CommandRecord('approach', COMMANDS['cleaner'], 'refused',
                                         'no IK solution clearance above the segment start'))
                lost = True
                continue
            if first:                                 # the segment starts a little later
                m = replace(m, q=m.q[first:], times=m.times[first:] - m.times[first],
                            T_world_tool=m.T_world_tool[first:])
            via = lead.q if (lead is not None and not lost) else None
            res = self.free_move('cleaner', lead.kind if lead is not None else 'approach',
                                 q_pre, log, via=self._via_to(via, q_pre),
                                 via_times=lead.times if via is not None else None,
                                 tool_contact_first=self._lift if after_contact else 0.0)
            lead = None
            if not res.ok:
                lost = True
                aborted = self._after_failure(res, log)
                if aborted:
                    break
                continue
            n_keep = self._clear_retract(m)
            if n_keep < 2:
                log.append(CommandRecord('contact', COMMANDS['contact'], 'refused',
                                         'no clear retract along the tool axis from the '
                                         'segment end'))
                lost = True
                continue
            res = self.arms.contact_path(m.times[:n_keep], m.T_world_tool[:n_keep], process)
            ct = float(res.values.get('contact_time', 0.0))
            contact_time += ct
            peak = max(peak, res.peak_force)
            log.append(CommandRecord('contact', COMMANDS['contact'], res.outcome, res.reason,
                                     res.duration, res.peak_force, contact_time=ct))
            if res.ok:
                swept.append(apply(invert(plan.T_world_part), m.T_world_tool[:n_keep, :3, 3]))
            after_contact = True
            lost = not res.ok
            if lost:
                aborted = self._after_failure(res, log)
                if aborted:
                    break
        if not aborted:
            via = lead.q if (lead is not None and not lost and lead.kind == 'retreat') else None
            home = self.homes['cleaner']
            res = self.free_move('cleaner', 'retreat', home, log, via=self._via_to(via, home),
                                 via_times=lead.times if via is not None else None,
                                 tool_contact_first=self._lift if after_contact else 0.0)
            if res.outcome == 'aborted' and self.recover(log):
                self.free_move('cleaner', 'retreat', home, log)
        failed = [c for c in log if c.outcome != 'succeeded']
        outcome = 'aborted' if aborted else ('partial' if failed else 'succeeded')
        reasons = [f'{c.kind}: {c.reason}' for c in failed]
        reason = '; '.join(([aborted] if aborted else []) + reasons[:4]
                           + ([f'... {len(reasons) - 4} more'] if len(reasons) > 4 else []))
        return PassOutcome(plan.setup_index, plan.pass_number, outcome, reason, log,
                           contact_time, peak, time.monotonic() - t0,
                           sum(c.planning_time for c in log), swept)

    def _after_failure(self, res: CommandResult, log: list) -> str:
        """After a failed motion: '' to go on with the pass (recovered, or nothing moved), or
        why the pass ends (stopped, the driver lost, the arm stuck)."""
        if 'stopped by' in res.reason or res.reason.startswith(DRIVER_LOST):
            return res.reason
        if res.outcome == 'aborted' and not self.recover(log):
            return 'stuck: the arm could neither back out nor move home'
        return ''

    @property
    def _lift(self) -> float:
        """m of travel a move right after a contact path may keep face contact (lift-off)."""
        return self.planner.settings.clearance + 0.01

    def _pre_contact(self, m: Motion, q_lead: NDArray | None = None, max_trim: float = 0.3
                     ) -> tuple[NDArray | None, int]:
        """(q (7,), k): the cleaner ``clearance`` above the contact's pose k (where the driver's
        contact command starts its straight approach), seeded from the planned contact joints;
        k = 0 when the first pose allows it (reachable, and clear at the free moves' margin:
        the free move ends there), else the first of the segment's first ``max_trim`` poses
        that does ((None, 0): none). ``q_lead`` (7,): the end of the plan's lead-in (approach
        or transit), the planner's own solution above the segment start, tried first."""
        q_holder = self.arms.joint_positions('holder')
        for k in range(0, max(1, int(len(m.q) * max_trim)) + 1):
            if k > len(m.q) - 2:
                break
            q, ok = self.planner.lift_joints(m.T_world_tool[k], m.q[k], 200 if k == 0 else 100,
                                             q_lead if k == 0 else None)
            if ok and self.motions.path_valid('cleaner', q[None], q_holder)[0]:
                return q, k
        return None, 0

    def _clear_retract(self, m: Motion, max_trim: float = 0.3) -> int:
        """How many of the segment's poses to send so that the driver's retract (``clearance``
        back along the tool axis from the last one) is clear: all when it is, else the segment
        shortened from its end by up to ``max_trim`` of its poses (0: none found)."""
        q_holder = self.arms.joint_positions('holder')
        n = len(m.q)
        for k in range(n, max(1, int(n * (1 - max_trim))) - 1, -1):
            q_up, ok = self.planner.lift_joints(m.T_world_tool[k - 1], m.q[k - 1])
            if ok and self.motions.path_valid('cleaner', np.vstack([m.q[k - 1], q_up]),
                                              q_holder, self._lift)[0]:
                return k
        return 0

    def _via_to(self, via: NDArray | None, q_goal: NDArray) -> NDArray | None:
        """``via`` when it ends where the goal is (the planned lead-in reaches the pose above
        the segment), else None (the plan dropped its lifted poses: plan a motion instead)."""
        if via is None or len(via) < 2:
            return None
        if np.abs(via[-1] - q_goal).max() >= 0.05:
            return None
        return np.vstack([via[:-1], q_goal])
