"""The in-process adapter of the job's ports: the sim cell, perception, the setup planner and the
pass executor called directly in one process (fast tests, benchmarks; the main job runs the same
sequencer over DDS, see nodes/cell_manager.py).

Decisions use what a real cell has: the camera frame, the arms' joint positions, the grasp as
observed by ICP. The sim's ground truth (part pose, paint) is read only by :meth:`evaluate`.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.config import Config, load_config
from cleaning_cell.core.geometry.transforms import invert
from cleaning_cell.core.job.executor import PassExecutor
from cleaning_cell.core.job.ports import CommandResult
from cleaning_cell.core.job.sequencer import JobError, PlanSummary, Seen


class SimArms:
    """The Arms port over a SimCell (commands block until the sim's result)."""

    def __init__(self, sim):
        self.sim = sim

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        return self.sim.joint_positions(arm)

    def move_joints(self, arm: str, times: NDArray, positions: NDArray) -> CommandResult:
        return self.sim.move_joints(arm, self.sim.joint_names(arm), times, positions)

    def contact_path(self, times: NDArray, poses: NDArray, process: object) -> CommandResult:
        return self.sim.run_contact_path(times, poses, process)

    def stop(self) -> str:
        return 'nothing to stop (in-process commands block)'


def observation_views(cell: Config) -> list[NDArray[np.float64]]:
    """The holder's observation configurations (cell.yaml ``observation.views``; default its
    home alone), (7,) rad each."""
    from cleaning_cell.config import ConfigError  # noqa: PLC0415

    if not cell.has('observation.views'):
        return [np.asarray(cell.get_vector('robots.holder.home', 7), float)]
    views = cell.get('observation.views')
    if not isinstance(views, list) or not views:
        raise ConfigError(f'{cell.source}: field \'observation.views\': a list of joint '
                          f'configurations, got {views!r}')
    out = []
    for k, q in enumerate(views):
        if (not isinstance(q, list) or len(q) != 7
                or not all(isinstance(v, (int, float)) for v in q)):
            raise ConfigError(f'{cell.source}: field \'observation.views[{k}]\': 7 joint '
                              f'angles (rad), got {q!r}')
        out.append(np.asarray(q, float))
    return out


def part_views(part: str, cell: Config) -> int:
    """How many observation views a parts.yaml part uses (``observation_views``, default 1),
    checked against cell.yaml's list."""
    from cleaning_cell.config import ConfigError  # noqa: PLC0415

    parts = load_config('parts.yaml')
    field = f'parts.{part}.observation_views'
    n = parts.get_int(field, lo=1, hi=100) if parts.has(field) else 1
    available = len(observation_views(cell))
    if n > available:
        raise ConfigError(f'{parts.source}: field {field!r}: {n} views, but cell.yaml '
                          f'observation.views has {available}')
    return n


#: m kept between the cleaning arm in contact and everything but the part under the tool face
#: (the sim's convex hulls touch a little earlier than the collision model's)
CONTACT_MARGIN = 0.002


def contact_check(motions, q_holder: NDArray):
    """A contact-configuration check for the pass planner from the free-motion planner's
    collision model (tool face on the part allowed, ``CONTACT_MARGIN``), or None without one."""
    collision = getattr(motions, 'collision', None)
    if collision is None:
        return None
    q_h = np.asarray(q_holder, float).copy()
    return lambda q: collision.is_valid(q_h, q, tool_contact=True, margin=CONTACT_MARGIN,
                                        moving='cleaner')


def make_free_motions(cell: Config, mesh, grasp: NDArray):
    """The collision-checked free-motion planner of the cell (pinocchio + coal collision
    model, OMPL): what every executor of the job plans its free moves with."""
    from cleaning_cell.settings.motion import cell_collision, free_motion_planner  # noqa: PLC0415

    return free_motion_planner(cell, cell_collision(cell, mesh.vertices, mesh.faces, grasp))


class InProcessCell:
    """The JobCell port in one process over a SimCell.

    Args:
        mesh: the prepared part mesh; sim: the SimCell holding it; cell: cell.yaml.
    """

    def __init__(self, mesh, sim, cell: Config | None = None,
                 process_file: str = 'process.yaml'):
        from cleaning_cell.configured import (  # noqa: PLC0415
            grasp_from_config,
            load_robot,
            settings_from_config,
        )
        from cleaning_cell.core.paths.pass_planner import PassPlanner  # noqa: PLC0415
        from cleaning_cell.core.setups.candidate_executor import make_executor  # noqa: PLC0415
        from cleaning_cell.settings.paths import (  # noqa: PLC0415
            arm_velocity_limits,
            process_from_config,
        )
        from cleaning_cell.settings.perception import stain_observer  # noqa: PLC0415
        from cleaning_cell.settings.setups import (
            executor_settings_from_config,  # noqa: PLC0415
            setup_planner,  # noqa: PLC0415
        )

        self.cell_cfg = cell if cell is not None else load_config('cell.yaml')
        self.mesh, self.sim = mesh, sim
        self.cleaner = load_robot('cleaner', self.cell_cfg)
        self.holder = load_robot('holder', self.cell_cfg)
        self.observer = stain_observer(mesh, load_config('perception.yaml'),
                                                  self.cell_cfg)
        self.process_file = process_file
        self.process = process_from_config(load_config(process_file))
        planner_cfg = load_config('planner.yaml').section('setup_planner.ros__parameters')
        self.planner = setup_planner(planner_cfg, self.cell_cfg, self.process.speed)
        self.planner.executor = make_executor(executor_settings_from_config(planner_cfg))
        settings = settings_from_config(load_config('trajectory.yaml'), self.cell_cfg)
        self.grasp = grasp_from_config(self.cell_cfg)
        self.passes_planner = PassPlanner(mesh, self.cleaner, settings, self.process,
                                          self.holder, self.grasp)
        holder_speed = arm_velocity_limits(self.cell_cfg, 'holder') * settings.velocity_scale
        self.motions = make_free_motions(self.cell_cfg, mesh, self.grasp)
        from cleaning_cell.core.setups.setup_planning import make_contact_check  # noqa: PLC0415
        self.planner.contact_check = make_contact_check(self.holder, self.grasp,
                                                        self.motions.collision, CONTACT_MARGIN)
        self.arms = SimArms(sim)
        self.executor = PassExecutor(self.arms, self.passes_planner, self.motions,
                                     holder_speed=holder_speed)
        self.views = observation_views(self.cell_cfg)
        self.plan_result = None
        self.stain_part = None
        self.images: list[tuple[str, np.ndarray]] = []

    # ------------------------------------------------------------------ JobCell
    def park(self, request_id: str = '', view: int = 0) -> list[dict]:
        return [c.as_dict() for c in self.executor.park(holder_view=self.views[view])]

    def observe(self) -> Seen:
        from cleaning_cell.core.setups.setup_planning import part_from_stain  # noqa: PLC0415

        frame = self.sim.capture()
        self.images.append((f'observation {len(self.images)}', frame.rgb))
        joints = {a: self.sim.joint_positions(a) for a in ('holder', 'cleaner')}
        T_flange = self.holder.fk_world(joints['holder'])
        prior = self.observer.prior_from_flange(T_flange)
        try:
            obs = self.observer.observe(frame.rgb, frame.points, prior=prior, joints=joints)
        except ValueError as exc:        # LocalisationError, SegmentationError
            raise JobError(str(exc)) from None
        # the grasp as observed: the part pose by ICP in the holder's flange frame
        self.grasp = invert(T_flange) @ obs.T_world_part
        self.passes_planner.T_flange_part = self.grasp
        self.motions.set_grasp(self.grasp)
        self.stain_part = part_from_stain(self.mesh, obs.passes)
        self.last_observation = obs
        return Seen(int((obs.passes > 0).sum()), float(obs.stained_area),
                    float(obs.performance.c_p), obs.T_world_part.tolist())

    def plan(self, executed: list[int]) -> PlanSummary:
        import time  # noqa: PLC0415

        if self.stain_part is None:
            raise JobError('no observation to plan from')
        t0 = time.perf_counter()
        plan = self.planner.plan(self.stain_part)
        self.plan_result = plan
        patches = [int((plan.assignment == k).sum()) for k in range(plan.n_setups)]
        return PlanSummary([int(n) for n in plan.passes], patches, int(plan.uncoverable.size),
                           float(plan.uncoverable_area), float(plan.cost), plan.summary(),
                           time.perf_counter() - t0)

    def present(self, setup_index: int, request_id: str = '') -> list[dict]:
        plan = self.plan_result
        q_seed = self.sim.joint_positions('holder')
        target = self.passes_planner.holder_target(plan.poses[setup_index], q_seed)
        if target is None or not target.success:
            return [{'kind': 'holder', 'outcome': 'refused',
                     'reason': f'no holder IK for setup {setup_index + 1}'}]
        return [c.as_dict() for c in self.executor.present(target.q)]

    def part_pose_now(self) -> NDArray[np.float64]:
        """T_world_part from the holder's joint positions x the observed grasp."""
        return self.holder.fk_world(self.sim.joint_positions('holder')) @ self.grasp

    def pass_region(self, setup_index: int, pass_number: int) -> NDArray[np.int64]:
        """Triangle ids pass ``pass_number`` of setup ``setup_index`` of the current plan
        targets."""
        from cleaning_cell.core.paths.pass_sets import patches_for_pass  # noqa: PLC0415

        plan, part = self.plan_result, self.planner.part
        mine = plan.assignment == setup_index
        return patches_for_pass(part.patch_ids[mine], part.passes[mine], pass_number)

    def stain_map(self) -> tuple[dict[int, int], dict[int, float]]:
        """({triangle id: passes seen > 0}, {triangle id: area m^2}) of the last observation."""
        obs = getattr(self, 'last_observation', None)
        passes = np.zeros(self.mesh.n_faces, np.int64) if obs is None else obs.passes
        ids = np.flatnonzero(np.asarray(passes) > 0)
        return ({int(i): int(passes[i]) for i in ids},
                {int(i): float(a) for i, a in enumerate(self.mesh.face_areas)})

    def run_pass(self, setup_index: int, pass_number: int, request_id: str = '',
                 process: dict | None = None) -> dict:
        """``process``: this pass's process parameters (the job's adjustment), else the
        cell's process file's."""
        from cleaning_cell.core.paths.oscillation import ProcessParameters  # noqa: PLC0415

        proc = self.process if process is None else ProcessParameters(**process)
        self.passes_planner.process = proc
        ids = self.pass_region(setup_index, pass_number)
        self.passes_planner.contact_valid = contact_check(
            self.motions, self.sim.joint_positions('holder'))
        pp = self.passes_planner.plan_pass(self.part_pose_now(), ids, pass_number, setup_index,
                                           q_start=self.sim.joint_positions('cleaner'),
                                           holder=None)
        if pp.unreachable_ids.size:     # the next plan gives them to another setup
            self.planner.refute(setup_index, pp.unreachable_ids)
        out = self.executor.run(pp, proc)
        self.observer.add_swept(self.passes_planner.swept_ids(out.swept_paths), request_id)
        d = out.as_dict()
        d.update(n_targets=int(pp.target_ids.size), coverage=float(pp.coverage.coverage),
                 segments=pp.n_segments, planning_time=pp.planning_time)
        return d

    # ------------------------------------------------------------------ evaluation only
    def evaluate(self) -> dict:
        """Ground truth (evaluation only, for the report): triangles still needing a pass
        (>= half a paint layer), their area, the area with traces, the paint volume left, and
        the error of the last ICP pose."""
        from cleaning_cell.core.geometry.transforms import rotation_angle  # noqa: PLC0415

        thick = self.sim.thickness()
        layer = self.sim.layer_thickness
        areas = self.mesh.face_areas
        needs, trace = thick >= 0.5 * layer, thick > 0.05 * layer
        if not hasattr(self, '_volume0'):
            self._volume0 = float((thick * areas).sum())
        out = {'faces_needing_a_pass': int(needs.sum()),
               'area_needing_a_pass_cm2': float(areas[needs].sum() * 1e4),
               'area_with_traces_cm2': float(areas[trace].sum() * 1e4),
               'paint_volume_left': (float((thick * areas).sum()) / self._volume0
                                     if self._volume0 > 0 else 0.0)}
        obs = getattr(self, 'last_observation', None)
        if obs is not None:
            T_true = self.sim.part_pose()
            out['pose_error_mm'] = float(np.linalg.norm(obs.T_world_part[:3, 3]
                                                        - T_true[:3, 3]) * 1000)
            out['pose_error_deg'] = float(np.degrees(rotation_angle(obs.T_world_part[:3, :3],
                                                                    T_true[:3, :3])))
        return out
