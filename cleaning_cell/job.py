"""The main job, in one process: prepare the demo part, observe it in the simulated cell, plan
setups, plan and execute the passes, observe again, replan what remains, and write a report.

This is the closed loop of ARCHITECTURE §1 on the same core and sim code the nodes wrap (the
nodes run the same steps over DDS). Ground truth is read only for the report's evaluation.

    python -m cleaning_cell.job [--part demo_bowl] [--out report] [--rounds 3]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cleaning_cell.config import ConfigError, load_config


@dataclass
class PassRecord:
    round: int
    setup: int
    pass_number: int
    n_targets: int
    coverage: float
    segments: int
    outcome: str
    contact_time: float
    sim_time: float
    peak_force: float
    reason: str = ''


@dataclass
class RoundRecord:
    round: int
    stained_faces_estimated: int
    stained_area_estimated_cm2: float
    stained_faces_true: int
    stained_area_true_cm2: float
    c_p: float
    pose_error_mm: float
    pose_error_deg: float
    trace_area_true_cm2: float = 0.0
    volume_left_true: float = 1.0
    plan: str = ''
    n_setups: int = 0
    uncoverable: int = 0
    planning_time: float = 0.0


@dataclass
class JobLog:
    rounds: list[RoundRecord] = field(default_factory=list)
    passes: list[PassRecord] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    started: float = field(default_factory=time.perf_counter)

    def say(self, text: str) -> None:
        stamp = f'[{time.perf_counter() - self.started:7.1f} s]'
        print(f'{stamp} {text}', flush=True)
        self.lines.append(f'{stamp} {text}')


def _pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    from cleaning_cell.core.transforms import rotation_angle  # noqa: PLC0415

    return (float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) * 1000),
            float(np.degrees(rotation_angle(T_est[:3, :3], T_true[:3, :3]))))


def run(part: str | None, out: Path, rounds: int, log: JobLog) -> dict:
    """Run the job; returns the summary dict written to ``out/summary.json``."""
    from cleaning_cell.core.observation import StainObserver  # noqa: PLC0415
    from cleaning_cell.core.pass_planner import PassPlanner  # noqa: PLC0415
    from cleaning_cell.core.robots import load_robot  # noqa: PLC0415
    from cleaning_cell.core.setup_planning import SetupPlanner, part_from_stain  # noqa: PLC0415
    from cleaning_cell.sim.abrasion import make_process  # noqa: PLC0415
    from cleaning_cell.sim.cell import SimCell  # noqa: PLC0415
    from cleaning_cell.tools.prepare_part import build_part, demo_part_name  # noqa: PLC0415

    out.mkdir(parents=True, exist_ok=True)
    cell_cfg = load_config('cell.yaml')
    process_cfg = load_config('process.yaml')
    name = part or demo_part_name()
    prepared = build_part(name)
    mesh, true_passes = prepared.mesh, prepared.stain.astype(np.int64)
    log.say(f'part {name!r}: {mesh.n_faces} triangles, {mesh.total_area * 1e4:.1f} cm^2; '
            f'stain {int((true_passes > 0).sum())} triangles (ground truth, for the report only)')

    sim = SimCell.from_passes(mesh.vertices, mesh.faces, true_passes, cell_cfg)
    layer = sim.layer_thickness
    observer = StainObserver.from_config(mesh, load_config('perception.yaml'), cell_cfg)
    planner = SetupPlanner.from_config(
        load_config('planner.yaml').section('setup_planner.ros__parameters'), cell_cfg)
    cleaner = load_robot('cleaner', cell_cfg)
    holder = load_robot('holder', cell_cfg)
    passes_planner = PassPlanner(mesh, cleaner, holder=holder)
    process = make_process(**process_cfg.get('process'))
    images = []

    def observe(tag: str):
        for arm in ('holder', 'cleaner'):
            home = (holder if arm == 'holder' else cleaner).home
            res = sim.move_joints(arm, sim.joint_names(arm), [_move_time(sim, arm, home)],
                                  [home])
            if res.outcome != 'succeeded':
                log.say(f'  {arm} to its observation pose: {res.outcome}: {res.reason}')
        frame = sim.capture()
        images.append((tag, frame.rgb))
        joints = {a: sim.joint_positions(a) for a in ('holder', 'cleaner')}
        prior = observer.prior_from_flange(sim.tcp_pose('holder'))
        obs = observer.observe(frame.rgb, frame.points, prior=prior, joints=joints)
        return obs

    volume0 = float((sim.thickness() * mesh.face_areas).sum())

    def true_state():
        """Ground truth (evaluation only): triangles still needing a pass (>= half a paint
        layer left), their area (cm^2), the area with any visible trace (> 5 % of a layer), and
        the stain volume left as a fraction of the initial one."""
        thick = sim.thickness()
        needs = thick >= 0.5 * layer
        trace = thick > 0.05 * layer
        return (int(needs.sum()), float(mesh.face_areas[needs].sum() * 1e4),
                float(mesh.face_areas[trace].sum() * 1e4),
                float((thick * mesh.face_areas).sum()) / volume0 if volume0 > 0 else 0.0)

    executed_rows: list[int] = []
    for r in range(rounds + 1):
        try:
            obs = observe(f'observation {r}')
        except ValueError as exc:   # LocalisationError, SegmentationError
            log.say(f'observation {r} refused: {exc}; the job stops here')
            break
        err_mm, err_deg = _pose_error(obs.T_world_part, sim.part_pose())
        n_true, a_true, a_trace, vol = true_state()
        rec = RoundRecord(r, int((obs.passes > 0).sum()), obs.stained_area * 1e4, n_true, a_true,
                          obs.performance.c_p, err_mm, err_deg, trace_area_true_cm2=a_trace,
                          volume_left_true=vol)
        log.rounds.append(rec)
        log.say(f'observation {r}: part at {err_mm:.2f} mm / {err_deg:.2f} deg from truth; '
                f'{rec.stained_faces_estimated} stained triangles seen '
                f'({rec.stained_area_estimated_cm2:.1f} cm^2; truth {n_true}, {a_true:.1f} '
                f'cm^2, traces on {a_trace:.1f} cm^2, {vol:.1%} of the paint left); '
                f'C_p {obs.performance.c_p:.4f}')
        if rec.stained_faces_estimated == 0 or r == rounds:
            break
        t0 = time.perf_counter()
        plan = planner.plan(part_from_stain(mesh, obs.passes))
        rec.planning_time = time.perf_counter() - t0
        rec.plan, rec.n_setups, rec.uncoverable = plan.summary(), plan.n_setups, \
            int(plan.uncoverable.size)
        log.say(f'  plan: {plan.summary()} in {rec.planning_time:.1f} s '
                f'({plan.n_candidates} candidates, n_rfc {plan.n_rfc})')
        patch_ids = planner.part.patch_ids
        patch_passes = planner.part.passes
        for k in range(plan.n_setups):
            mine = plan.assignment == k
            ids, n = patch_ids[mine], patch_passes[mine]
            T_world_part = plan.poses[k]
            target = passes_planner.holder_target(T_world_part)
            if target is None or not target.success:
                log.say(f'  setup {k + 1}: the holder cannot present the part; skipped')
                continue
            res = sim.move_joints('holder', sim.joint_names('holder'),
                                  [_move_time(sim, 'holder', target.q)], [target.q])
            if res.outcome != 'succeeded':
                log.say(f'  setup {k + 1}: holder move {res.outcome}: {res.reason}')
                continue
            # the part pose the sim actually holds (the plan's, up to IK tolerance)
            T_held = sim.part_pose()
            executed_rows.append(int(plan.rows[k]))
            for pp in passes_planner.plan_setup(T_held, ids, n, setup_index=k,
                                                q_start=sim.joint_positions('cleaner')):
                prec = _execute_pass(sim, pp, process, r, k, passes_planner, cleaner)
                log.passes.append(prec)
                log.say(f'  setup {k + 1}/{plan.n_setups} pass {pp.pass_number}: '
                        f'{prec.n_targets} patches, coverage {prec.coverage:.3f}, '
                        f'{prec.segments} segments -> {prec.outcome} '
                        f'({prec.contact_time:.1f} s contact, peak {prec.peak_force:.1f} N)'
                        + (f': {prec.reason}' if prec.reason else ''))
    n_true, a_true, a_trace, vol = true_state()
    final = {'faces_needing_a_pass': n_true, 'area_needing_a_pass_cm2': a_true,
             'area_with_traces_cm2': a_trace, 'paint_volume_left': vol}
    log.say(f'end (ground truth): {n_true} triangles ({a_true:.1f} cm^2) still need a pass, '
            f'traces on {a_trace:.1f} cm^2, {vol:.1%} of the paint left')
    summary = _write_report(out, name, mesh, log, images, final, sim)
    sim.close()
    return summary


def _move_time(sim, arm: str, q_target: np.ndarray) -> float:
    """Duration (s) of a joint move to q_target at 50 % of the slowest joint's velocity limit."""
    a = sim.world.arms[arm]
    dq = np.abs(np.asarray(q_target) - sim.joint_positions(arm))
    return float(max(0.5, (dq / (0.5 * np.asarray(a.velocity))).max()))


def _recover(sim, cleaner, lift: float = 0.25) -> str:
    """After a failed motion: back the tool off the surface (3 cm along its axis), rise
    ``lift`` m in world z (out of a concave part), then go home. '' or the reason."""
    from cleaning_cell.sim.motion import solve_tcp_ik  # noqa: PLC0415

    T = sim.tcp_pose('cleaner').copy()
    T[:3, 3] -= 0.03 * T[:3, 2]
    for step in (None, lift):
        if step is not None:
            T[2, 3] += step
        q, ok = solve_tcp_ik(cleaner, T, sim.joint_positions('cleaner'))
        if ok:
            sim.move_joints('cleaner', sim.joint_names('cleaner'),
                            [_move_time(sim, 'cleaner', q)], [q])
    res = sim.move_joints('cleaner', sim.joint_names('cleaner'),
                          [_move_time(sim, 'cleaner', cleaner.home)], [cleaner.home])
    return '' if res.outcome == 'succeeded' else res.reason


def _execute_pass(sim, pp, process, r: int, k: int, passes_planner, cleaner) -> PassRecord:
    """Run a PassPlan's motions on the sim in order. When a motion fails, the tool is lifted,
    the arm goes home, and the pass goes on with a fresh approach to the next contact segment
    (the failure is recorded; the next observation sees what was missed)."""
    from cleaning_cell.core.joint_path import retime_start  # noqa: PLC0415

    joint_speed = passes_planner.settings.joint_speed
    contact_time = peak = 0.0
    t0 = sim.time
    failures: list[str] = []
    lost = False                  # the arm is not where the plan expects: re-approach
    for m in pp.motions:
        if lost and m.kind != 'contact':
            continue
        if lost:
            q_now = sim.joint_positions('cleaner')
            approach = passes_planner._approach(q_now, m, pp.T_world_part)
            t = retime_start(q_now, approach.q, approach.times, joint_speed)
            res = sim.move_joints('cleaner', sim.joint_names('cleaner'), t, approach.q[1:])
            if res.outcome != 'succeeded':
                failures.append(f're-approach: {res.reason}')
                _recover(sim, cleaner, passes_planner.settings.approach_height)
                continue
            lost = False
        if m.kind == 'contact':   # the driver approaches and retracts along the tool axis
            res = sim.run_contact_path(m.times, m.T_world_tool, process)
            peak = max(peak, res.peak_force)
            contact_time += float(res.values.get('contact_time', 0.0))
        else:                     # free move, retimed from where the arm really stands
            t = retime_start(sim.joint_positions('cleaner'), m.q, m.times, joint_speed)
            res = sim.move_joints('cleaner', sim.joint_names('cleaner'), t, m.q[1:])
        if res.outcome != 'succeeded':
            failures.append(f'{m.kind}: {res.reason}')
            why = _recover(sim, cleaner, passes_planner.settings.approach_height)
            if why:
                failures.append(f'recovery: {why}')
            lost = True
    outcome = 'succeeded' if not failures else 'partial'
    reason = '; '.join(failures)
    return PassRecord(r, k, pp.pass_number, int(pp.target_ids.size), pp.coverage.coverage,
                      pp.n_segments, outcome, contact_time, sim.time - t0, peak, reason)


def _write_report(out: Path, name: str, mesh, log: JobLog, images, final: dict, sim) -> dict:
    import matplotlib  # noqa: PLC0415

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415

    pics = []
    if images:
        sel = images[:4]
        fig, axes = plt.subplots(1, len(sel), figsize=(5 * len(sel), 3.9))
        for ax, (tag, rgb) in zip(np.atleast_1d(axes), sel, strict=True):
            ax.imshow(rgb)
            ax.set_title(tag)
            ax.axis('off')
        fig.tight_layout()
        fig.savefig(out / 'camera.png', dpi=90)
        plt.close(fig)
        pics.append('camera.png')
    if log.rounds:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        x = [rr.round for rr in log.rounds]
        ax.plot(x, [rr.stained_area_estimated_cm2 for rr in log.rounds], 'o-',
                label='seen by perception')
        ax.plot(x, [rr.stained_area_true_cm2 for rr in log.rounds], 's--',
                label='ground truth (sim)')
        ax.set_xlabel('observation')
        ax.set_ylabel('stained area, cm$^2$')
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / 'stain_area.png', dpi=90)
        plt.close(fig)
        pics.append('stain_area.png')
    first = log.rounds[0] if log.rounds else None
    removed = (1 - final['area_needing_a_pass_cm2'] / first.stained_area_true_cm2
               if first and first.stained_area_true_cm2 > 0 else 0.0)
    total_contact = sum(p.contact_time for p in log.passes)
    summary = {
        'part': name, 'triangles': int(mesh.n_faces),
        'rounds': [rr.__dict__ for rr in log.rounds],
        'passes': [pr.__dict__ for pr in log.passes],
        'true_stained_area_removed_fraction': removed, 'final_ground_truth': final,
        'contact_time_s': total_contact, 'sim_time_s': sim.time,
        'wall_time_s': time.perf_counter() - log.started,
    }
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    md = [f'# Cleaning job report: {name}', '',
          f'{mesh.n_faces} triangles, {mesh.total_area * 1e4:.1f} cm^2; simulated time '
          f'{sim.time:.1f} s, contact {total_contact:.1f} s, wall {summary["wall_time_s"]:.0f} s.',
          f'Ground truth at the end (evaluation only): stained area needing a pass down by '
          f'**{removed:.1%}** ({final["area_needing_a_pass_cm2"]:.1f} cm² left of '
          f'{first.stained_area_true_cm2 if first else 0:.1f}), traces on '
          f'{final["area_with_traces_cm2"]:.1f} cm², {final["paint_volume_left"]:.1%} of the '
          f'paint volume left.', '',
          'Stain area "truth" counts triangles with at least half a paint layer left (what one '
          'more pass is for); "seen" is what perception estimated from the camera alone.', '']
    md += ['## Observations', '',
           '| # | stained (seen) | area seen cm² | stained (truth) | area truth cm² | C_p | '
           'pose error mm / deg | plan | planning s |', '|' + '---|' * 9]
    for rr in log.rounds:
        md.append(f'| {rr.round} | {rr.stained_faces_estimated} | '
                  f'{rr.stained_area_estimated_cm2:.1f} | {rr.stained_faces_true} | '
                  f'{rr.stained_area_true_cm2:.1f} | {rr.c_p:.4f} | {rr.pose_error_mm:.2f} / '
                  f'{rr.pose_error_deg:.2f} | {rr.plan or "-"} | {rr.planning_time:.1f} |')
    md += ['', '## Passes', '', '| round | setup | pass | patches | coverage | segments | '
           'outcome | contact s | peak N | reason |', '|' + '---|' * 10]
    for p in log.passes:
        md.append(f'| {p.round} | {p.setup + 1} | {p.pass_number} | {p.n_targets} | '
                  f'{p.coverage:.3f} | {p.segments} | {p.outcome} | {p.contact_time:.1f} | '
                  f'{p.peak_force:.1f} | {p.reason} |')
    md += [''] + [f'![{p}]({p})' for p in pics]
    md += ['', '## Log', '', '```'] + log.lines + ['```', '']
    (out / 'report.md').write_text('\n'.join(md))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='cleaning_cell.job', description=__doc__.split('\n')[0])
    ap.add_argument('--part', default=None, help='part name in config/parts.yaml '
                    '(default: its demo_part)')
    ap.add_argument('--out', default='report', help='report folder (default: report)')
    ap.add_argument('--rounds', type=int, default=2,
                    help='observe-plan-clean rounds before the final observation (default 2)')
    args = ap.parse_args(argv)
    if args.rounds < 0:
        ap.error('--rounds must be >= 0')
    log = JobLog()
    try:
        summary = run(args.part, Path(args.out), args.rounds, log)
    except (ConfigError, ValueError) as exc:
        print(f'cleaning_cell.job: error: {exc}', file=sys.stderr)
        return 2
    print(f'report: {Path(args.out) / "report.md"} (stained area removed: '
          f'{summary["true_stained_area_removed_fraction"]:.1%})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
