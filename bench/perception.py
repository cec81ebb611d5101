"""Benchmark of perception (§VII): pose error and time with and without a prior, stained-triangle
precision / recall, passes accuracy and C_p error on rendered demo-bowl scenes and a SimCell frame.

    python bench/perception.py [--quick]

Runs open3d on one thread (OMP_NUM_THREADS=1, set before it is imported): the targets are per
core. Ground truth (true poses, stains) is read here only, never by the perception code.
"""
from __future__ import annotations

import os

os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / 'test')]

from render_scene import arm_clutter, random_part_pose, render_scene  # noqa: E402

from bench.report import markdown_table, write_section  # noqa: E402
from cleaning_cell.config import load_config  # noqa: E402
from cleaning_cell.configured import camera_from_config, load_robot  # noqa: E402
from cleaning_cell.core.geometry.stain import generate_stain  # noqa: E402
from cleaning_cell.core.geometry.surfaces import make_surface  # noqa: E402
from cleaning_cell.core.geometry.transforms import apply, invert, make_transform  # noqa: E402
from cleaning_cell.core.perception.cleaning_performance import cleaning_performance  # noqa: E402
from cleaning_cell.core.perception.localisation import (  # noqa: E402
    LocalisationError,
    arm_capsules,
    localise,
    part_model,
    pose_error,
)
from cleaning_cell.core.perception.stain_segmentation import segment_stain  # noqa: E402
from cleaning_cell.core.perception.triangle_passes import (  # noqa: E402
    stain_from_frame,
    view_part,
)
from cleaning_cell.settings.perception import (  # noqa: E402
    localisation_from_config,
    segmentation_from_config,
    visibility_from_config,
)

RGB_NOISE = 3.0   # colour noise of the rendered frames, 0..255 units (the sim renders none)


def perturbed(T: np.ndarray, rng: np.random.Generator, dt: float, dr_deg: float) -> np.ndarray:
    """T moved by a random translation of ``dt`` m and a rotation of ``dr_deg`` degrees."""
    u = rng.normal(size=3)
    a = rng.normal(size=3)
    out = T.copy()
    out[:3, 3] += dt * u / np.linalg.norm(u)
    out[:3, :3] = Rotation.from_rotvec(np.radians(dr_deg) * a / np.linalg.norm(a)).as_matrix() \
        @ T[:3, :3]
    return out


def stain_scores(est_passes: np.ndarray, observed: np.ndarray, truth: np.ndarray
                 ) -> tuple[float, float, float]:
    """(precision, recall, passes accuracy) of stained-triangle detection on observed ones."""
    det, gt = (est_passes > 0) & observed, (truth > 0) & observed
    tp = int((det & gt).sum())
    return (tp / max(int(det.sum()), 1), tp / max(int(gt.sum()), 1),
            float(np.mean(est_passes[gt] == truth[gt])) if gt.any() else float('nan'))


def p90(x: list[float]) -> float:
    return float(np.percentile(x, 90))


def run(n_poses: int) -> str:
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cell, cfg, sim = load_config('cell.yaml'), load_config('perception.yaml'), \
        load_config('sim.yaml')
    camera = camera_from_config(cell)
    sigma = cell.get_float('camera.depth_noise_sigma_at_1m')
    loc_params = localisation_from_config(cfg)
    seg_params = segmentation_from_config(cfg)
    vis_params = visibility_from_config(cfg, sigma)
    mesh = make_surface('demo_bowl')
    t0 = time.perf_counter()
    model = part_model(mesh, loc_params)
    t_model = time.perf_counter() - t0
    parts = load_config('parts.yaml')
    st = 'parts.demo_bowl.stain'
    truth = generate_stain(mesh, parts.get_int(f'{st}.n_faces'), parts.get_int(f'{st}.seed'),
                           parts.get_int(f'{st}.n_blobs'), parts.get_int(f'{st}.max_passes'))
    clean = np.array(sim.get_vector('part.clean_color', 3))
    dark = np.array(sim.get_vector('part.layer_darkening', 3))
    palette = clean * dark ** np.arange(4)[:, None] / 255.0

    rng = np.random.default_rng(2024)
    rows = {k: [] for k in ('et', 'er', 't', 'et_p', 'er_p', 't_p', 'used', 'prec', 'rec',
                            'pass', 'cp_rel', 'area_rel', 'refused')}
    for i in range(n_poses):
        T = random_part_pose(rng, camera)
        s = render_scene(mesh, T, truth, camera, sigma, seed=100 + i, clutter=arm_clutter(T),
                         colours=palette, rgb_noise=RGB_NOISE)
        try:
            r = localise(s.cloud, camera, model, loc_params)
            et, er = pose_error(r.T_world_part, T, model.symmetry)
            rows['et'].append(et * 1000)
            rows['er'].append(np.degrees(er))
            rows['t'].append(r.timings['total'])
        except LocalisationError:
            rows['refused'].append(i)
        prior = perturbed(T, rng, rng.uniform(0, 0.02), rng.uniform(0, 5.0))
        rp = localise(s.cloud, camera, model, loc_params, prior)
        et, er = pose_error(rp.T_world_part, T, model.symmetry)
        rows['et_p'].append(et * 1000)
        rows['er_p'].append(np.degrees(er))
        rows['t_p'].append(rp.timings['total'])
        rows['used'].append(rp.used_prior)
        frame = stain_from_frame(model.projector, rp.T_camera_part, camera, s.rgb, s.depth,
                                 None, seg_params, vis_params)
        prec, rec, acc = stain_scores(frame.estimate.passes, frame.estimate.observed, truth)
        rows['prec'].append(prec)
        rows['rec'].append(rec)
        rows['pass'].append(acc)
        # one pass everywhere: C_p from segmented before/after frames vs the true one
        after = np.maximum(truth.astype(int) - 1, 0)
        s2 = render_scene(mesh, T, after, camera, sigma, seed=200 + i, clutter=arm_clutter(T),
                          colours=palette, rgb_noise=RGB_NOISE)
        v1 = view_part(model.projector, rp.T_camera_part, camera, s.depth, vis_params)
        v2 = view_part(model.projector, rp.T_camera_part, camera, s2.depth, vis_params)
        region = v1.visible & v2.visible
        if (s.pixel_passes[region] > 0).sum() < 50:
            continue                         # the stain is out of view in this pose
        seg1 = segment_stain(s.rgb, region, seg_params, v1.normals)
        seg2 = segment_stain(s2.rgb, region, seg_params, v2.normals)
        cp = cleaning_performance(seg1.labels > 0, seg2.labels > 0, region).c_p
        cp_true = cleaning_performance(s.pixel_passes > 0, s2.pixel_passes > 0, region).c_p
        rows['cp_rel'].append(abs(cp - cp_true) / cp_true)
        f2 = stain_from_frame(model.projector, rp.T_camera_part, camera, s2.rgb, s2.depth,
                              None, seg_params, vis_params)
        seen = frame.estimate.observed & f2.estimate.observed
        a = mesh.face_areas
        removed = a[seen & (frame.estimate.passes > 0)].sum() - a[seen & (f2.estimate.passes
                                                                          > 0)].sum()
        removed_true = a[seen & (truth > 0)].sum() - a[seen & (after > 0)].sum()
        rows['area_rel'].append(abs(removed - removed_true) / removed_true)

    med = statistics.median
    body = [f'demo_bowl ({mesh.n_faces} triangles, {mesh.total_area * 1e4:.0f} cm^2), '
            f'{n_poses} random poses in view (cleaned side to the camera within 50 deg, any '
            f'spin), depth noise sigma = {sigma * 1000:.1f} mm at 1 m (x z^2), an arm-like box '
            f'behind the part, colour noise sigma = {RGB_NOISE:g}/255, stain of '
            f'{int((truth > 0).sum())} triangles in the sim palette. '
            f'One open3d thread. Model build (once per mesh): {t_model:.2f} s.', '']
    n_ok = len(rows['et'])
    body.append(markdown_table(
        ['case', 'pose error median (mm / deg)', 'p90 (mm / deg)', 'time median (s)',
         'time max (s)', 'note'],
        [['no prior', f'{med(rows["et"]):.2f} / {med(rows["er"]):.3f}' if n_ok else '-',
          f'{p90(rows["et"]):.2f} / {p90(rows["er"]):.3f}' if n_ok else '-',
          f'{med(rows["t"]):.3f}' if n_ok else '-', f'{max(rows["t"]):.3f}' if n_ok else '-',
          f'{len(rows["refused"])} refused'],
         ['prior within 2 cm / 5 deg', f'{med(rows["et_p"]):.2f} / {med(rows["er_p"]):.3f}',
          f'{p90(rows["et_p"]):.2f} / {p90(rows["er_p"]):.3f}', f'{med(rows["t_p"]):.3f}',
          f'{max(rows["t_p"]):.3f}', f'prior kept in {sum(rows["used"])}/{n_poses}']]))
    body.append('')
    body.append(markdown_table(
        ['stain (localised with the prior)', 'median', 'min'],
        [['stained-triangle precision (visible triangles)', f'{med(rows["prec"]):.3f}',
          f'{min(rows["prec"]):.3f}'],
         ['stained-triangle recall', f'{med(rows["rec"]):.3f}', f'{min(rows["rec"]):.3f}'],
         ['passes correct on visible stained triangles', f'{med(rows["pass"]):.3f}',
          f'{min(rows["pass"]):.3f}'],
         ['C_p relative error (one pass over all, pixels)',
          f'{med(rows["cp_rel"]):.4f}' if rows['cp_rel'] else '-',
          f'max {max(rows["cp_rel"]):.4f}' if rows['cp_rel'] else '-'],
         ['stained area removed, relative error (triangles, m^2)',
          f'{med(rows["area_rel"]):.4f}' if rows['area_rel'] else '-',
          f'max {max(rows["area_rel"]):.4f}' if rows['area_rel'] else '-']]))
    body.append('')
    body.append(sim_frame(mesh, model, truth, camera, cell, sim, loc_params, seg_params,
                          vis_params))
    return '\n'.join(body)


def sim_frame(mesh, model, truth, camera, cell, sim, loc_params, seg_params, vis_params) -> str:
    """One frame of the real SimCell (both arms, the held part, the sim's stain texture)."""
    try:
        from cleaning_cell.settings.sim import sim_cell  # noqa: PLC0415
    except ImportError as exc:
        return f'SimCell frame: not run ({exc}).'
    try:
        layer = sim.get_float('part.layer_thickness')
        with sim_cell(mesh.vertices, mesh.faces, truth * layer, cell, sim,
                      load_config('trajectory.yaml')) as sc:
            frame = sc.capture()
            T_true = sc.part_pose()
            grasp = make_transform(cell.get_vector('grasp.xyz', 3),
                                   cell.get_vector('grasp.rpy', 3))
            prior = sc.tcp_pose('holder') @ grasp
            caps = []
            for arm in ('holder', 'cleaner'):
                rob = load_robot(arm, cell)
                q = sc.joint_positions(arm)
                pts = np.vstack([rob.T_world_base[:3, 3],
                                 apply(rob.T_world_base, rob.joint_origins(q)),
                                 rob.fk_world(q)[:3, 3]])
                caps += arm_capsules(pts, 0.085, 0.03 if arm == 'cleaner' else None)
    except Exception as exc:  # the sim is another module: report, do not fail the benchmark
        return f'SimCell frame: not run ({type(exc).__name__}: {exc}).'
    lines = ['SimCell frame (start pose, both arms in view, the sim\'s own texture); arm points '
             'dropped within 8.5 cm of the links (joint states + forward kinematics):', '']
    out = []
    cases = (('no prior, arms not removed', None, []), ('no prior', None, caps),
             ('prior = holder flange x grasp', prior, caps))
    for name, pr, ex in cases:
        try:
            r = localise(frame.points.astype(np.float64), camera, model, loc_params, pr, ex)
        except LocalisationError as exc:
            out.append([name, 'refused', str(exc), '', '', ''])
            continue
        et, er = pose_error(r.T_world_part, T_true, model.symmetry)
        fr = stain_from_frame(model.projector, invert(camera.T_world_camera) @ r.T_world_part,
                              camera, frame.rgb, frame.depth.astype(np.float64), None,
                              seg_params, vis_params)
        prec, rec, acc = stain_scores(fr.estimate.passes, fr.estimate.observed, truth)
        out.append([name, f'{et * 1000:.2f} / {np.degrees(er):.3f}',
                    f'{r.timings["total"]:.3f}', f'{prec:.3f}', f'{rec:.3f}', f'{acc:.3f}'])
    lines.append(markdown_table(['case', 'pose error (mm / deg)', 'time (s)', 'precision',
                                 'recall', 'passes correct'], out))
    return '\n'.join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='5 poses instead of 20')
    args = ap.parse_args()
    body = run(5 if args.quick else 20)
    write_section('perception', body)
    print(body)


if __name__ == '__main__':
    main()
