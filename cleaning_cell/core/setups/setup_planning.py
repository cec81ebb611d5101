"""Setup planning end to end: candidate setups from the reachability of the cleaning arm (and of
the holding arm through the grasp), the plan (MILP and/or branch-and-bound), replanning from the
passes still needed, and the patches no setup reaches.

ROS-free: ``cleaning_cell.nodes.setup_planner`` wraps :class:`SetupPlanner`.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.transforms import apply, invert, rotate
from cleaning_cell.core.setups.candidate_executor import CandidateExecutor
from cleaning_cell.core.setups.cost_model import (
    CostModel,
    CoverProblem,
    build_cover_problem,
    sequence_time,
)
from cleaning_cell.core.setups.parallel_sampling import ParallelReach
from cleaning_cell.core.setups.setup_milp import solve_milp
from cleaning_cell.core.setups.setup_sampling import (
    DESCENT_VARIANTS,
    KEEP_MODES,
    SAMPLERS,
    Candidates,
    CountingReach,
    ReachFn,
    eliminate_dominated,
    fine_uniform,
    hierarchical,
    random_sampling,
)
from cleaning_cell.core.setups.setup_search import (
    BOUNDS,
    BRANCHINGS,
    SearchResult,
    branch_and_bound,
    relative_gap,
)
from cleaning_cell.core.setups.setup_space import SetupSpace

SOLVERS = ('auto', 'milp', 'branch_and_bound')
CONFIRM = ('none', 'exact')
PatchReach = Callable[[NDArray[np.float64]], NDArray[np.bool_]]   # T_world_part -> (P,) bool
SAMPLING_SHARE = 0.6     # of search.time_limit the candidate sampling of a plan call may use
MIN_SOLVE_TIME = 0.05    # s, what a solver gets when sampling used the whole time limit


class PlanCancelledError(Exception):
    """:attr:`SetupPlanner.cancelled` said stop (the node shuts down): no plan."""


class _SamplingTimeError(Exception):
    """The sampling deadline passed (raised by the timed reach function, caught by the
    planner, which keeps the setups evaluated so far)."""


# --------------------------------------------------------------------------- settings

@dataclass(frozen=True)
class PlannerSettings:
    """How candidates are sampled and which solver plans (planner.yaml ``sampling``, ``search``).

    Grid and descent steps are one length (m) for every translation axis and one angle (rad) for
    every rotation axis of the setup space; ``coarse_counts`` has one count per axis.
    """

    sampler: str = 'hierarchical'
    fine_step: float = 0.05
    fine_step_angle: float = math.radians(10.0)
    coarse_counts: tuple[int, ...] = (3, 3, 6)
    refine_order: tuple[str, ...] = ()
    descent: str = 'CA_XY'
    descent_step: float = 0.05
    descent_step_angle: float = math.radians(10.0)
    descent_max_iter: int = 100
    max_rfc: int = 20000
    keep: str = 'visited'
    random_seed: int = 0
    random_max_samples: int = 200
    solver: str = 'auto'
    time_limit: float = 10.0
    guiding: bool = True
    pruning: bool = True
    forced_move: bool = True
    bound: str = 'strong'
    branching: str = 'element'
    confirm: str = 'none'
    confirm_rounds: int = 3
    confirm_collision: bool = False

    def __post_init__(self) -> None:
        checks = [('sampler', SAMPLERS), ('descent', tuple(DESCENT_VARIANTS)),
                  ('keep', KEEP_MODES),
                  ('solver', SOLVERS), ('bound', BOUNDS), ('branching', BRANCHINGS),
                  ('confirm', CONFIRM)]
        for name, choices in checks:
            if getattr(self, name) not in choices:
                raise ValueError(f'{name} {getattr(self, name)!r} not one of {list(choices)}')
        for name in ('time_limit', 'fine_step', 'fine_step_angle', 'descent_step',
                     'descent_step_angle'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)!r}')

    def steps(self, space: SetupSpace, kind: str = 'fine') -> NDArray[np.float64]:
        """(D,) per-axis steps of the fine grid (``kind='fine'``) or of the descent."""
        lin, ang = ((self.fine_step, self.fine_step_angle) if kind == 'fine'
                    else (self.descent_step, self.descent_step_angle))
        return np.array([ang if a.is_rotation else lin for a in space.axes])


# --------------------------------------------------------------------------- candidates

def sample_candidates(space: SetupSpace, reach: ReachFn | CountingReach,
                      settings: PlannerSettings, target: ArrayLike | None = None,
                      weights: ArrayLike | None = None) -> Candidates:
    """Candidate setups by ``settings.sampler`` (dominated ones removed).

    Args:
        reach: sample (D,) -> (P,) bool.
        target: (P,) bool patches the samplers try to cover (default all).
        weights: (P,) descent score per patch (default 1: the paper's |P|).
    """
    fine_counts = space.counts_for_steps(settings.steps(space, 'fine'))
    descent_steps = settings.steps(space, 'descent')
    if settings.sampler == 'fine_uniform':
        return fine_uniform(space, reach, fine_counts)
    if settings.sampler == 'hierarchical':
        if len(settings.coarse_counts) != space.dim:
            raise ValueError(f'coarse_counts {list(settings.coarse_counts)} need {space.dim} '
                             f'values ({", ".join(space.names)})')
        return hierarchical(space, reach, settings.coarse_counts, fine_counts, settings.descent,
                            descent_steps, target, weights,
                            settings.refine_order or None, settings.descent_max_iter,
                            settings.max_rfc, settings.keep)
    return random_sampling(space, reach, settings.random_seed, settings.random_max_samples,
                           settings.descent, descent_steps, target, weights,
                           settings.descent_max_iter, keep=settings.keep)


# --------------------------------------------------------------------------- solving

def solve(pb: CoverProblem, settings: PlannerSettings) -> tuple[SearchResult, dict]:
    """Plan ``pb`` with ``settings.solver``; 'auto' runs the MILP and, unless it proved the
    optimum, branch-and-bound too (together within ``settings.time_limit``: branch-and-bound
    gets what the MILP left, at least ``MIN_SOLVE_TIME``), and keeps the cheaper
    plan (the MILP on ties). Both search lazily over growing element sets (exact).

    Returns:
        (the chosen result, {solver name: result} of every solver run).
    """
    runs: dict[str, SearchResult] = {}
    t0 = time.perf_counter()
    if settings.solver in ('auto', 'milp'):
        runs['milp'] = solve_milp(pb, settings.time_limit)
    if settings.solver == 'branch_and_bound' or (
            settings.solver == 'auto' and not runs['milp'].proved):
        left = max(settings.time_limit - (time.perf_counter() - t0), MIN_SOLVE_TIME)
        runs['branch_and_bound'] = branch_and_bound(
            pb, left, guiding=settings.guiding, pruning=settings.pruning,
            forced_move=settings.forced_move, bound=settings.bound,
            branching=settings.branching, lazy_rows=True)
    best = min(runs.values(), key=lambda r: (r.cost, r.solver != 'milp'))
    lb = max(r.lower_bound for r in runs.values())
    if any(r.proved for r in runs.values()):
        lb = best.cost
    if lb > best.lower_bound:
        best = replace(best, lower_bound=lb, gap=relative_gap(best.cost, lb),
                       proved=best.proved or relative_gap(best.cost, lb) <= 1e-9)
    return best, runs


@dataclass
class SetupPlan:
    """A setup plan over the patches given to the planner.

    Attributes:
        rows: (q,) candidate rows of the setups, in execution order.
        samples: (q, D) their configuration-space samples; poses: (q, 4, 4) T_world_part.
        passes: (q,) passes each setup performs.
        assignment: (P,) setup position (0..q-1) cleaning each patch; -1 for a clean patch and
            for an uncoverable one.
        cost: T, s, of the reachable patches (inf only if the solver found no plan in its
            time bound); setup_time, contact_time, reposition_time: its parts, s.
        solver, proved, gap, lower_bound, status: of the chosen solver; solve_time: s of all
            solver runs; n_expansions: branch-and-bound nodes (0 if it did not run).
        uncoverable: (k,) patch positions (into the caller's arrays) needing passes that no
            candidate reaches; uncoverable_area: m^2.
        n_rfc: reachability function calls spent on the candidates.
    """

    rows: NDArray[np.int64]
    samples: NDArray[np.float64]
    poses: NDArray[np.float64]
    passes: NDArray[np.int64]
    assignment: NDArray[np.int64]
    cost: float
    setup_time: float
    contact_time: float
    reposition_time: float
    solver: str
    proved: bool
    gap: float
    lower_bound: float
    status: str
    solve_time: float
    n_expansions: int
    uncoverable: NDArray[np.int64]
    uncoverable_area: float
    n_rfc: int = 0
    n_candidates: int = 0
    runs: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    @property
    def n_setups(self) -> int:
        return int(self.rows.size)

    @property
    def nothing_to_clean(self) -> bool:
        """No patch needs a pass: the plan is empty and complete."""
        return self.solver == 'none'

    def summary(self) -> str:
        """One line for logs and status messages."""
        if self.nothing_to_clean:
            s = 'nothing to clean: no patch needs a pass (0 setups)'
        elif self.n_setups == 0 and self.uncoverable.size:
            s = (f'nothing reachable: none of the {self.uncoverable.size} stained patches '
                 f'({self.uncoverable_area * 1e4:.2f} cm^2) is reached from any of the '
                 f'{self.n_rfc} setups sampled: 0 setups')
        else:
            s = (f'{self.n_setups} setups, T = {self.cost:.1f} s ({self.solver}, '
                 f'{"proved optimal" if self.proved else f"gap {self.gap:.2%}"})')
            if self.uncoverable.size:
                s += (f'; {self.uncoverable.size} patches ({self.uncoverable_area * 1e4:.2f} '
                      'cm^2) unreachable')
        for note in self.notes:
            s += f'; {note}'
        return s


def empty_plan(n_patches: int, dim: int, note: str = '') -> SetupPlan:
    """The plan of a map where no patch needs a pass: no setups, every patch assigned -1,
    cost 0, proved (solver ``'none'``)."""
    return SetupPlan(
        rows=np.zeros(0, np.int64), samples=np.zeros((0, dim)), poses=np.zeros((0, 4, 4)),
        passes=np.zeros(0, np.int64), assignment=np.full(n_patches, -1, np.int64), cost=0.0,
        setup_time=0.0, contact_time=0.0, reposition_time=0.0, solver='none', proved=True,
        gap=0.0, lower_bound=0.0, status='nothing to clean', solve_time=0.0, n_expansions=0,
        uncoverable=np.zeros(0, np.int64), uncoverable_area=0.0,
        notes=[note] if note else [])


def uncoverable(candidates: Candidates, passes: ArrayLike) -> NDArray[np.int64]:
    """(k,) positions of patches needing passes that no candidate reaches."""
    n = np.asarray(passes).reshape(-1)
    if n.shape != (candidates.cover.shape[1],):
        raise ValueError(f'passes {n.shape} must match the candidates\' '
                         f'{candidates.cover.shape[1]} patches')
    return np.flatnonzero((n > 0) & ~candidates.covered)


def plan_setups(candidates: Candidates, areas: ArrayLike, passes: ArrayLike, cost: CostModel,
                settings: PlannerSettings, space: SetupSpace | None = None,
                setup_times: ArrayLike | None = None) -> SetupPlan:
    """The least-time plan over ``candidates`` for the patches with passes > 0.

    Patches no candidate reaches are reported (``uncoverable``) and the rest planned.

    Args:
        areas: (P,) m^2; passes: (P,) int passes still needed (0 = clean).
        space: maps the chosen samples to poses (default: identity poses).
        setup_times: (M,) s per candidate (default cost.setup_time).
    """
    a = np.asarray(areas, dtype=np.float64).reshape(-1)
    n = np.asarray(passes).reshape(-1).astype(np.int64)
    P = candidates.cover.shape[1]
    if a.shape != (P,) or n.shape != (P,):
        raise ValueError(f'areas {a.shape} and passes {n.shape} must be ({P},) like the '
                         f'candidates\' cover {candidates.cover.shape}')
    pb = build_cover_problem(candidates.cover, a, n, cost, setup_times)
    best, runs = solve(pb, settings)
    rows = np.array([int(pb.option_pose[v]) for v in best.options], dtype=np.int64)
    levels = np.array([int(pb.option_level[v]) for v in best.options], dtype=np.int64)
    return _finish(candidates, pb, best, runs, rows, levels, a, n, cost, space, setup_times)


def _finish(candidates: Candidates, pb: CoverProblem, best: SearchResult, runs: dict,
            rows: NDArray, levels: NDArray, a: NDArray, n: NDArray, cost: CostModel,
            space: SetupSpace | None, setup_times: ArrayLike | None) -> SetupPlan:
    P = candidates.cover.shape[1]
    ts = (np.full(len(candidates), cost.setup_time) if setup_times is None
          else np.asarray(setup_times, dtype=np.float64))
    need = (n > 0) & candidates.covered
    # first cover in execution order, each setup taking only patches within its passes
    assignment = np.full(P, -1, dtype=np.int64)
    for pos, (j, L) in enumerate(zip(rows.tolist(), levels.tolist(), strict=True)):
        take = need & (assignment < 0) & candidates.cover[j] & (n <= L)
        assignment[take] = pos
    complete = not np.any(need & (assignment < 0))
    keep = [pos for pos in range(rows.size) if np.any(assignment == pos)]
    remap = np.full(rows.size + 1, -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    assignment = np.where(assignment >= 0, remap[assignment], -1)
    rows = rows[keep]
    passes = np.array([int(n[assignment == k].max()) for k in range(rows.size)], np.int64)
    t_setup = float(ts[rows].sum())
    t_contact = float(cost.contact_time(a[assignment >= 0], n[assignment >= 0]))
    t_rep = float(cost.reposition_time * passes.sum())
    total = t_setup + t_contact + t_rep if complete else math.inf
    samples = candidates.samples[rows]
    poses = (space.poses(samples) if space is not None and rows.size
             else np.repeat(np.eye(4)[None], rows.size, axis=0))
    unc = np.flatnonzero((n > 0) & ~candidates.covered)
    return SetupPlan(
        rows=rows, samples=samples, poses=poses, passes=passes, assignment=assignment,
        cost=total, setup_time=t_setup, contact_time=t_contact, reposition_time=t_rep,
        solver=best.solver, proved=best.proved and complete,
        gap=best.gap if complete else 1.0, lower_bound=best.lower_bound, status=best.status,
        solve_time=float(sum(r.time for r in runs.values())),
        n_expansions=int(runs['branch_and_bound'].n_expansions) if 'branch_and_bound' in runs
        else 0,
        uncoverable=unc, uncoverable_area=float(a[unc].sum()), n_rfc=candidates.n_rfc,
        n_candidates=len(candidates), runs=runs)


def replan(candidates: Candidates, areas: ArrayLike, passes_left: ArrayLike, cost: CostModel,
           settings: PlannerSettings, executed: Sequence[int] = (),
           space: SetupSpace | None = None) -> SetupPlan:
    """Plan what remains after the setups ``executed`` (candidate rows, in order).

    ``passes_left`` (P,) are the passes perception still reports per patch. The part is in the
    last executed setup, so staying there costs no setup time; any candidate (executed ones
    included) may be planned again.
    """
    ex = [int(j) for j in executed]
    for j in ex:
        if not 0 <= j < len(candidates):
            raise ValueError(f'executed setup {j} is not a candidate row '
                             f'(0..{len(candidates) - 1})')
    ts = np.full(len(candidates), cost.setup_time)
    if ex:
        ts[ex[-1]] = 0.0
    return plan_setups(candidates, areas, passes_left, cost, settings, space, ts)


def check_plan(plan: SetupPlan, candidates: Candidates, areas: ArrayLike, passes: ArrayLike,
               cost: CostModel, setup_times: ArrayLike | None = None) -> float:
    """T, s, of the plan's setup order recomputed by the first-cover rule (for tests/benchmarks).

    Differs from ``plan.cost`` only if a setup would take patches needing more passes than it
    performs, which the planner never assigns.
    """
    return sequence_time(plan.rows.tolist(), candidates.cover, areas, passes, cost, setup_times)


# --------------------------------------------------------------------------- reach functions

def make_patch_reach(reach, mesh, patch_ids: ArrayLike, T_world_base: ArrayLike
                     ) -> PatchReach:
    """T_world_part (4, 4) -> (P,) bool: the patches ``patch_ids`` (faces of ``mesh``) the arm
    reaches, all three vertices with the tool axis about the inward face normal.

    Same answer as ``reachability.reachable_patches``; checks vertex k only for faces whose
    earlier vertices passed (a face needs all three), which saves work on unreachable faces.

    Args:
        reach: a ``Reachability`` (``.check(points, axes)``, base frame).
        mesh: a PartMesh (vertices, faces, face_normals in the part frame).
        T_world_base: (4, 4) the arm's base in the world.
    """
    ids = np.asarray(patch_ids, dtype=np.int64).reshape(-1)
    T_base_world = invert(np.asarray(T_world_base, dtype=np.float64))
    F = np.asarray(mesh.faces)[ids]
    V = np.asarray(mesh.vertices)
    N = np.asarray(mesh.face_normals)[ids]

    def patch_reach(T_world_part: NDArray[np.float64]) -> NDArray[np.bool_]:
        T = T_base_world @ np.asarray(T_world_part, dtype=np.float64)
        inward = -rotate(T, N)
        alive = np.arange(ids.size)
        for k in range(3):
            if alive.size == 0:
                break
            ok = np.asarray(reach.check(apply(T, V[F[alive, k]]), inward[alive]), dtype=bool)
            alive = alive[ok]
        out = np.zeros(ids.size, dtype=bool)
        out[alive] = True
        return out

    return patch_reach


def make_holder_check(holder, T_flange_part: ArrayLike, ik_seeds: int = 4,
                      rng_seed: int = 3) -> Callable[[NDArray[np.float64]], bool]:
    """T_world_part -> bool: the holding arm reaches the flange pose that puts the part there
    through the grasp ``T_flange_part`` (4, 4) (pose IK on the holder, ``ik.solve_pose_ik``)."""
    from cleaning_cell.core.kinematics.ik import solve_pose_ik  # noqa: PLC0415

    T_part_flange = invert(np.asarray(T_flange_part, dtype=np.float64))
    T_base_world = invert(holder.T_world_base)

    def holder_ok(T_world_part: NDArray[np.float64]) -> bool:
        T = T_base_world @ np.asarray(T_world_part, dtype=np.float64) @ T_part_flange
        return bool(solve_pose_ik(holder, T, seeds=ik_seeds, rng_seed=rng_seed).success)

    return holder_ok


ContactCheck = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.bool_]]


def make_contact_check(holder, T_flange_part: ArrayLike, collision, margin: float
                       ) -> ContactCheck:
    """(T_world_part (4, 4), Q (N, 7) cleaner joints) -> (N,) bool: the cleaning arm at each
    q touches nothing but the part under its tool face (``collision``: the cell's
    CellCollision, its part on the holder's flange through the grasp ``T_flange_part``;
    ``margin`` m) while the holder presents the part at T_world_part (its joint target as the
    trajectory generator solves it, ``joint_path.holder_joint_target``; no solution: False)."""
    from cleaning_cell.core.paths.joint_path import holder_joint_target  # noqa: PLC0415

    grasp = np.asarray(T_flange_part, dtype=np.float64)
    cache: dict = {}

    def contact_ok(T_world_part: NDArray[np.float64], Q: NDArray[np.float64]
                   ) -> NDArray[np.bool_]:
        key = tuple(np.round(T_world_part, 9).reshape(-1).tolist())
        if key not in cache:
            res = holder_joint_target(holder, T_world_part, grasp)
            cache[key] = res.q if res is not None and res.success else None
        q_h = cache[key]
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, 7)
        if q_h is None:
            return np.zeros(len(Q), bool)
        return np.array([collision.is_valid(q_h, q, tool_contact=True, margin=margin,
                                            moving='cleaner') for q in Q], bool)

    return contact_ok


class CollisionCheckedReach:
    """An exact Reachability (IK solutions in ``last_q``) whose solutions must also pass the
    contact check for the setup pose :attr:`T_world_part` (set it before each query)."""

    def __init__(self, exact, contact_ok: ContactCheck):
        self.exact, self.contact_ok = exact, contact_ok
        self.T_world_part: NDArray[np.float64] | None = None

    def check(self, points: ArrayLike, axes: ArrayLike) -> NDArray[np.bool_]:
        ok = np.asarray(self.exact.check(points, axes), dtype=bool)
        if ok.any() and self.T_world_part is not None:
            idx = np.flatnonzero(ok)
            ok[idx] = self.contact_ok(self.T_world_part, self.exact.last_q[idx])
        return ok


def make_reach_fn(space: SetupSpace, patch_reach: PatchReach, n_patches: int,
                  holder_ok: Callable[[NDArray[np.float64]], bool] | None = None) -> ReachFn:
    """sample (D,) -> (P,) bool: the patches reached in that setup; nothing when the holder
    cannot present the part there."""
    def reach_fn(sample: NDArray[np.float64]) -> NDArray[np.bool_]:
        T = space.pose(sample)
        if holder_ok is not None and not holder_ok(T):
            return np.zeros(n_patches, dtype=bool)
        return patch_reach(T)

    return reach_fn


# --------------------------------------------------------------------------- the pipeline

@dataclass
class Part:
    """What the planner needs of a part: the mesh and the stained patches.

    Attributes:
        mesh: PartMesh (part frame).
        patch_ids: (P,) face indices of the stained patches, ascending; passes: (P,) passes;
        areas: (P,) m^2 (default the mesh's face areas).
    """

    mesh: object
    patch_ids: NDArray[np.int64]
    passes: NDArray[np.int64]
    areas: NDArray[np.float64]

    def __post_init__(self) -> None:
        self.patch_ids = np.asarray(self.patch_ids, dtype=np.int64).reshape(-1)
        self.passes = np.asarray(self.passes).reshape(-1).astype(np.int64)
        self.areas = np.asarray(self.areas, dtype=np.float64).reshape(-1)
        n = self.patch_ids.size
        if self.passes.shape != (n,) or self.areas.shape != (n,):
            raise ValueError(f'patch_ids ({n}), passes {self.passes.shape} and areas '
                             f'{self.areas.shape} must have the same length')
        if n and (np.any(np.diff(self.patch_ids) <= 0) or self.patch_ids[0] < 0):
            raise ValueError('patch_ids must be distinct, ascending face indices')
        if n and self.patch_ids[-1] >= self.mesh.n_faces:
            raise ValueError(f'patch id {int(self.patch_ids[-1])} is not a face of the part '
                             f'({self.mesh.n_faces} faces)')
        if (self.passes < 0).any() or not np.isfinite(self.areas).all() or (self.areas < 0).any():
            raise ValueError('passes must be >= 0 and areas finite and >= 0')


class SetupPlanner:
    """The configured pipeline: space, cost model, reachability of the cleaner (fast, and exact
    to confirm), the holder check; caches candidates per part and patch set for replanning."""

    def __init__(self, space: SetupSpace, cost: CostModel, settings: PlannerSettings,
                 cleaner_reach, T_world_cleaner: ArrayLike, exact_reach=None,
                 holder_ok: Callable[[NDArray[np.float64]], bool] | None = None):
        self.space = space
        self.cost = cost
        self.settings = settings
        self.cleaner_reach = cleaner_reach
        self.exact_reach = exact_reach
        self.T_world_cleaner = np.asarray(T_world_cleaner, dtype=np.float64)
        self.holder_ok = holder_ok
        self._holder_cache: dict = {}
        self._full: Candidates | None = None      # candidates over the sampled patch set
        self._mesh = None
        self._ids = np.zeros(0, dtype=np.int64)   # the sampled patch set, sorted
        self._cols = np.zeros(0, dtype=np.int64)
        self.candidates: Candidates | None = None
        self.part: Part | None = None
        self.sampling_time = 0.0
        self.sampling_note = ''
        #: polled during a plan call (each reachability evaluation, before each solver run):
        #: True raises PlanCancelledError within one evaluation
        self.cancelled: Callable[[], bool] = lambda: False
        #: with ``settings.confirm_collision``: the exact check also needs each IK solution
        #: clear of the cell (:func:`make_contact_check`; set by whoever has the collision
        #: model), so that a patch the arm reaches only through the holder or the table goes
        #: to another setup
        self.contact_check: ContactCheck | None = None
        #: the last plan (its rows are candidate rows of the cached candidates)
        self.last_plan: SetupPlan | None = None
        #: (sample (D,), face ids) the pass planner found no contact path over
        self._refuted: list[tuple[NDArray[np.float64], NDArray[np.int64]]] = []
        #: where candidate setups are evaluated (candidate_executor.make_executor; None or
        #: serial: here, one after another); the caller owns and closes it
        self.executor: CandidateExecutor | None = None

    def _holder(self, T_world_part: NDArray[np.float64]) -> bool:
        key = tuple(np.round(T_world_part, 9).reshape(-1).tolist())
        if key not in self._holder_cache:
            self._holder_cache[key] = self.holder_ok(T_world_part)
        return self._holder_cache[key]

    def candidates_for(self, part: Part, deadline: float | None = None) -> Candidates:
        """Candidate setups of this part's patches: sampled once per mesh and patch set; a
        later patch set within the sampled one (a replan: fewer patches left) reuses them.

        ``deadline`` (``time.perf_counter()`` s): sampling stops there and keeps the setups
        evaluated so far (non-dominated), noted in :attr:`sampling_note`.
        """
        ids = np.asarray(part.patch_ids, dtype=np.int64)
        full = self._full
        reuse = (full is not None and self._mesh is part.mesh
                 and np.isin(ids, self._ids).all())
        if not reuse:
            t0 = time.perf_counter()
            pr = make_patch_reach(self.cleaner_reach, part.mesh, ids, self.T_world_cleaner)
            fn = make_reach_fn(self.space, pr, ids.size,
                               self._holder if self.holder_ok is not None else None)

            def poll() -> None:
                if self.cancelled():
                    raise PlanCancelledError('planning cancelled')
                if deadline is not None and time.perf_counter() > deadline:
                    raise _SamplingTimeError

            def timed(sample: NDArray[np.float64]) -> NDArray[np.bool_]:
                poll()
                return fn(sample)
            counting = CountingReach(self.space, timed)
            if self.executor is not None and self.executor.kind != 'serial':
                # the same function, without this planner's caches (pickled to the workers)
                counting.parallel = ParallelReach(
                    self.executor, make_reach_fn(self.space, pr, ids.size, self.holder_ok), poll)
            self.sampling_note = ''
            try:
                full = sample_candidates(self.space, counting, self.settings, None,
                                         part.areas)
            except _SamplingTimeError:
                keys = [k for k in counting._mine if k in counting.store]
                S = np.array([counting._mine[k] for k in keys]).reshape(-1, self.space.dim)
                C = np.array([counting.store[k] for k in keys], bool).reshape(-1, ids.size)
                full = eliminate_dominated(Candidates(S, C, len(keys),
                                                      f'{self.settings.sampler} (stopped)'))
                self.sampling_note = (f'sampling stopped at the time limit after {len(keys)} '
                                      'setups evaluated')
            self.sampling_time = time.perf_counter() - t0
            self._full, self._mesh, self._ids = full, part.mesh, ids.copy()
            # the last plan's view belongs to the old samples (its rows are not these): the
            # view of the new ones is made below, from the cover with the drops applied
            self.candidates = None
            for sample, faces in self._refuted:       # what execution refuted stays refuted
                self._drop(sample, faces)
        cols = np.searchsorted(self._ids, ids) if self._ids.size else np.zeros(0, np.int64)
        self._cols = cols
        self.candidates = Candidates(full.samples, full.cover[:, cols], full.n_rfc, full.method)
        self.part = part
        return self.candidates

    def plan(self, part: Part, executed: Sequence[int] = ()) -> SetupPlan:
        """Plan (or, with ``executed`` candidate rows, replan) the part's stained patches; with
        ``confirm='exact'`` the plan's setups are re-checked by exact IK and the plan is
        recomputed while a setup loses an assigned patch.

        The whole call keeps to ``settings.time_limit``: the sampling of new candidates gets
        ``SAMPLING_SHARE`` of it (then stops, keeping what it evaluated), the solvers what is
        left (at least ``MIN_SOLVE_TIME`` each round), the exact check stops at the limit (the
        setups it did not reach stay as the fast test found them; noted in the plan). A map
        with no patch needing a pass gives the empty plan (:func:`empty_plan`, "nothing to
        clean") without sampling.
        """
        t0 = time.perf_counter()
        limit = self.settings.time_limit
        if part.patch_ids.size == 0 or not (part.passes > 0).any():
            self.part = part
            return empty_plan(part.patch_ids.size, self.space.dim)
        cands = self.candidates_for(part, t0 + SAMPLING_SHARE * limit)
        plan = None
        unconfirmed = 0
        for _ in range(self.settings.confirm_rounds):
            if self.cancelled():
                raise PlanCancelledError('planning cancelled')
            left = max(limit - (time.perf_counter() - t0), MIN_SOLVE_TIME)
            plan = replan(cands, part.areas, part.passes, self.cost,
                          replace(self.settings, time_limit=left), executed, self.space)
            if self.exact_reach is None:
                break
            changed, unconfirmed = self._confirm(part, cands, plan, t0 + limit)
            if not changed:
                break
            if unconfirmed:      # out of time: reassign what the exact check refuted, once
                plan = replan(cands, part.areas, part.passes, self.cost,
                              replace(self.settings, time_limit=MIN_SOLVE_TIME), executed,
                              self.space)
                break
        if self.sampling_note:
            plan.notes.append(self.sampling_note)
        if unconfirmed:
            plan.notes.append(f'exact check stopped at the time limit: {unconfirmed} of '
                              f'{plan.n_setups} setups not confirmed')
        if self._refuted:
            plan.notes.append(f'{sum(f.size for _, f in self._refuted)} (setup, triangle) '
                              'pairs refuted by pass planning left out')
        self.last_plan = plan
        return plan

    def refute(self, setup_index: int, face_ids: ArrayLike) -> int:
        """The pass planner found no contact path over ``face_ids`` (mesh face indices) with
        the part at setup ``setup_index`` (0-based) of the last plan, although the reachability
        tests said it reaches them (the raster's IK, the clearance above a segment or the
        collision check refuted it). Those (setup, face) pairs leave the candidates' cover, for
        every later plan of this part (also after a re-sampling), so that a replan gives the
        faces to another setup or reports them uncoverable instead of planning the same pass
        again. Returns the number of pairs removed now."""
        plan = self.last_plan
        if plan is None or not 0 <= setup_index < plan.n_setups or self._full is None:
            raise ValueError(f'setup {setup_index} is not a setup of the last plan '
                             f'({0 if plan is None else plan.n_setups} setups)')
        faces = np.unique(np.asarray(face_ids, dtype=np.int64).reshape(-1))
        sample = np.asarray(self._full.samples[int(plan.rows[setup_index])], float).copy()
        if faces.size:
            self._refuted.append((sample, faces))
        return self._drop(sample, faces)

    def _drop(self, sample: NDArray[np.float64], faces: NDArray[np.int64]) -> int:
        """Clear the cover of ``faces`` by the cached candidate at ``sample``."""
        full = self._full
        rows = np.flatnonzero(np.all(np.isclose(full.samples, sample, atol=1e-9), axis=1))
        cols = np.searchsorted(self._ids, faces)
        keep = cols < self._ids.size
        cols = cols[keep][self._ids[cols[keep]] == faces[keep]]
        n = int(full.cover[np.ix_(rows, cols)].sum()) if rows.size and cols.size else 0
        if n:
            full.cover[np.ix_(rows, cols)] = False
            if self.candidates is not None:       # the view the last plan used
                mine = np.isin(self._cols, cols)
                self.candidates.cover[np.ix_(rows, np.flatnonzero(mine))] = False
        return n

    def _confirm(self, part: Part, cands: Candidates, plan: SetupPlan,
                 deadline: float = math.inf) -> tuple[bool, int]:
        """Exact-check each planned setup on its assigned patches; drop the ones that fail from
        its cover. Returns (anything changed: replan needed, setups left unchecked because
        ``deadline`` (``time.perf_counter()`` s) passed)."""
        changed = False
        for pos, j in enumerate(plan.rows.tolist()):
            if time.perf_counter() > deadline:
                return changed, plan.n_setups - pos
            mine = np.flatnonzero(plan.assignment == pos)
            reach = self.exact_reach
            if self.settings.confirm_collision and self.contact_check is not None:
                reach = CollisionCheckedReach(self.exact_reach, self.contact_check)
                reach.T_world_part = np.asarray(plan.poses[pos], dtype=np.float64)
            pr = make_patch_reach(reach, part.mesh, part.patch_ids[mine],
                                  self.T_world_cleaner)
            ok = pr(plan.poses[pos])
            if not ok.all():
                cands.cover[j, mine[~ok]] = False
                self._full.cover[j, self._cols[mine[~ok]]] = False
                changed = True
        return changed, 0


def part_from_stain(mesh, passes_per_face: ArrayLike) -> Part:
    """Part with every face needing passes > 0 as a patch (areas from the mesh)."""
    n = np.asarray(passes_per_face).reshape(-1)
    if n.shape != (mesh.n_faces,):
        raise ValueError(f'passes ({n.shape}) must have one value per face ({mesh.n_faces})')
    ids = np.flatnonzero(n > 0)
    return Part(mesh, ids, n[ids].astype(np.int64), np.asarray(mesh.face_areas)[ids])
