"""The §III cost model (setup time, contact time per pass, repositioning) and the covering problem
it turns setup planning into, shared by the branch-and-bound search, the MILP and brute force.

Cost of a plan (an ordered list of setups), with patch i cleaned in the *first* setup of the plan
that reaches it (the assignment rule)::

    T = sum over setups s of  t_s(s) + t_e(s)
    t_e(s) = sum_k [ A_k(s) / (w v) + t_r ]     k = 1 .. N_max(s)

where A_k(s) is the area of the patches assigned to s that need at least k passes, w the swept
width of the tool (tip diameter x (1 - overlap)), v the tool speed, t_r the repositioning estimate
per pass, N_max(s) the most passes any assigned patch needs. The contact part sums to
``sum_i a_i N_i / (w v)`` whatever the plan, so plans differ only in setups and passes.

Covering problem: a setup is split into *options* (pose j, level L): "pose j, L passes", covering
the patches of pose j needing at most L passes, at fixed cost t_s(j) + L t_r. A set of options
covering every patch, each pose at most once, is a plan; sorted by level (most passes first) and
assigned by first cover its cost is exactly the options' costs plus the constant contact time, and
the cheapest such set is the cheapest ordered plan under the assignment rule. Options do not
depend on order, which keeps branch-and-bound, MILP and brute force exact and comparable.
Patches reached by the same set of options are merged into *elements* (exact).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.setups.setup_sampling import non_dominated


@dataclass(frozen=True)
class CostModel:
    """Times of §III, all in seconds.

    Attributes:
        setup_time: t_s, s: changing the part pose (holder move, re-localisation).
        tool_width: w, m: width swept by one raster line (tip diameter x (1 - overlap)).
        tool_speed: v, m/s: sweep speed in contact.
        reposition_time: t_r, s per pass: approach, retract and moves between disjoint patches.
    """

    setup_time: float
    tool_width: float
    tool_speed: float
    reposition_time: float

    def __post_init__(self) -> None:
        for name in ('setup_time', 'reposition_time'):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f'CostModel.{name} must be finite and >= 0, got {v!r}')
        for name in ('tool_width', 'tool_speed'):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f'CostModel.{name} must be finite and > 0, got {v!r}')

    @property
    def area_rate(self) -> float:
        """m^2/s swept in contact: w v."""
        return self.tool_width * self.tool_speed

    def pass_areas(self, areas: ArrayLike, passes: ArrayLike) -> NDArray[np.float64]:
        """(N_max,) m^2: area of the patches needing at least k passes, k = 1..N_max.

        Args:
            areas: (n,) m^2 patch areas; passes: (n,) int passes needed (0 = clean).
        """
        a, n = _areas_passes(areas, passes)
        top = int(n.max()) if n.size else 0
        return np.array([a[n >= k].sum() for k in range(1, top + 1)], dtype=np.float64)

    def contact_time(self, areas: ArrayLike, passes: ArrayLike) -> float:
        """s in contact to give each patch its passes: sum_i a_i N_i / (w v)."""
        a, n = _areas_passes(areas, passes)
        return float(np.dot(a, n) / self.area_rate)

    def execution_time(self, areas: ArrayLike, passes: ArrayLike) -> float:
        """t_e, s, of one setup cleaning these patches: contact + t_r per pass (0 if none)."""
        a, n = _areas_passes(areas, passes)
        top = int(n.max()) if n.size else 0
        return self.contact_time(a, n) + self.reposition_time * top

    def cleaning_rate(self, areas: ArrayLike, passes: ArrayLike,
                      setup_time: float | None = None) -> float:
        """R = area / (t_m + t_s), m^2/s, of a setup cleaning these patches (0 if none)."""
        a, n = _areas_passes(areas, passes)
        t_s = self.setup_time if setup_time is None else setup_time
        denom = self.execution_time(a, n) + t_s
        return float(a[n > 0].sum() / denom) if denom > 0 and a.size else 0.0


def _areas_passes(areas: ArrayLike, passes: ArrayLike) -> tuple[NDArray, NDArray]:
    a = np.asarray(areas, dtype=np.float64).reshape(-1)
    n = np.asarray(passes).reshape(-1)
    if a.shape != n.shape:
        raise ValueError(f'areas {a.shape} and passes {n.shape} must have the same shape')
    if n.size and (n.min() < 0 or not np.issubdtype(n.dtype, np.integer)):
        raise ValueError('passes must be non-negative integers')
    n = n.astype(np.int64)
    keep = n > 0
    return a[keep], n[keep]


# --------------------------------------------------------------------------- ordered plans

def first_cover(order: Sequence[int], cover: ArrayLike) -> NDArray[np.int64]:
    """(P,) position in ``order`` of the first setup covering each patch, -1 if none does.

    Args:
        order: setup indices (rows of ``cover``) in execution order.
        cover: (M, P) bool, cover[j, i] = setup j reaches patch i.
    """
    C = np.asarray(cover, dtype=bool)
    out = np.full(C.shape[1], -1, dtype=np.int64)
    for pos, j in enumerate(order):
        out[(out < 0) & C[j]] = pos
    return out


def sequence_time(order: Sequence[int], cover: ArrayLike, areas: ArrayLike, passes: ArrayLike,
                  cost: CostModel, setup_times: ArrayLike | None = None) -> float:
    """T, s, of an ordered plan under the first-cover rule (inf if a patch is left uncovered).

    Every setup in ``order`` pays its setup time, even one left with nothing to clean.

    Args:
        order: setup indices in execution order; cover: (M, P) bool; areas: (P,) m^2;
        passes: (P,) int (patches with 0 passes need nothing); setup_times: (M,) s, default t_s.
    """
    C = np.asarray(cover, dtype=bool)
    a = np.asarray(areas, dtype=np.float64)
    n = np.asarray(passes, dtype=np.int64)
    ts = (np.full(C.shape[0], cost.setup_time) if setup_times is None
          else np.asarray(setup_times, dtype=np.float64))
    where = first_cover(order, C)
    if ((where < 0) & (n > 0)).any():
        return float('inf')
    total = 0.0
    for pos, j in enumerate(order):
        mine = where == pos
        total += ts[j] + cost.execution_time(a[mine], n[mine])
    return total


# --------------------------------------------------------------------------- covering problem

@dataclass
class CoverProblem:
    """Options x elements: the exact covering problem both planners solve.

    Attributes:
        patches: (P,) int indices (into the caller's patch arrays) of the patches to clean.
        element_of: (P,) int element of each of those patches.
        element_area: (E,) m^2; element_contact: (E,) s (sum a_i N_i / (w v));
        element_passes: (E,) int passes each patch of the element needs.
        option_pose: (V,) int pose (row of the caller's cover) of each option;
        option_level: (V,) int passes the option performs; option_cost: (V,) s, t_s + L t_r.
        option_cover: (V, E) bool.
        required: (E,) bool: elements a plan must cover explicitly; every other element has
            all the options of some required element (covering that one covers it), so covering
            the required ones covers all (exact row reduction).
        pose_setup_time: (M,) s setup time of each pose.
        contact_total: s, constant contact time of any complete plan.
        uncoverable: (k,) int patch indices (caller's) needing passes that no pose reaches.
    """

    patches: NDArray[np.int64]
    element_of: NDArray[np.int64]
    element_area: NDArray[np.float64]
    element_contact: NDArray[np.float64]
    element_passes: NDArray[np.int64]
    option_pose: NDArray[np.int64]
    option_level: NDArray[np.int64]
    option_cost: NDArray[np.float64]
    option_cover: NDArray[np.bool_]
    pose_setup_time: NDArray[np.float64]
    reposition_time: float
    contact_total: float
    uncoverable: NDArray[np.int64]
    n_poses: int = field(default=0)
    _required: NDArray[np.bool_] | None = field(default=None, repr=False)

    @property
    def required(self) -> NDArray[np.bool_]:
        """(E,) bool, see the class docstring (computed on first use)."""
        if self._required is None:
            self._required = _required_elements(self.option_cover)
        return self._required

    @property
    def n_elements(self) -> int:
        return int(self.element_area.shape[0])

    @property
    def n_options(self) -> int:
        return int(self.option_pose.shape[0])

    def plan_cost(self, options: Sequence[int]) -> float:
        """T, s, of a set of options (inf if it leaves an element uncovered)."""
        opts = list(options)
        covered = (self.option_cover[opts].any(axis=0) if opts
                   else np.zeros(self.n_elements, dtype=bool))
        if not covered.all():
            return float('inf')
        return self.contact_total + float(self.option_cost[opts].sum())

    def order(self, options: Sequence[int]) -> list[int]:
        """The options in execution order: most passes first, then by pose index."""
        return sorted(options, key=lambda v: (-int(self.option_level[v]),
                                              int(self.option_pose[v]), int(v)))


def build_cover_problem(cover: ArrayLike, areas: ArrayLike, passes: ArrayLike, cost: CostModel,
                        setup_times: ArrayLike | None = None,
                        drop_dominated: bool = True) -> CoverProblem:
    """The covering problem of poses ``cover`` over the patches with passes > 0.

    Args:
        cover: (M, P) bool, cover[j, i] = pose j reaches patch i.
        areas: (P,) m^2; passes: (P,) int passes still needed (0 = clean, ignored).
        cost: the cost model; setup_times: (M,) s per pose (default cost.setup_time; 0 for the
            pose the part is already in when replanning).
        drop_dominated: remove options another option covers with no greater cost (exact).
    """
    C = np.asarray(cover, dtype=bool)
    if C.ndim != 2:
        raise ValueError(f'cover must be (M, P) bool, got shape {C.shape}')
    M, P = C.shape
    a = np.asarray(areas, dtype=np.float64).reshape(-1)
    n = np.asarray(passes).reshape(-1)
    if a.shape != (P,) or n.shape != (P,):
        raise ValueError(f'areas {a.shape} and passes {n.shape} must be ({P},) for cover '
                         f'{C.shape}')
    if n.size and (n.min() < 0 or not np.issubdtype(n.dtype, np.integer)):
        raise ValueError('passes must be non-negative integers')
    n = n.astype(np.int64)
    ts = (np.full(M, cost.setup_time) if setup_times is None
          else np.asarray(setup_times, dtype=np.float64).reshape(-1))
    if ts.shape != (M,) or not np.isfinite(ts).all() or (ts < 0).any():
        raise ValueError(f'setup_times must be ({M},) finite and >= 0, got {ts.shape}')

    needed = np.flatnonzero(n > 0)
    reached = C[:, needed].any(axis=0) if M else np.zeros(needed.size, dtype=bool)
    uncoverable = needed[~reached]
    patches = needed[reached]
    # elements: patches with the same (set of poses, passes), numbered by their first patch
    key = np.hstack([np.packbits(C[:, patches], axis=0).T.astype(np.int64),
                     n[patches, None]]) if patches.size else np.zeros((0, 1), np.int64)
    if patches.size:
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        rank = np.empty(first.size, dtype=np.int64)
        rank[np.argsort(first, kind='stable')] = np.arange(first.size)
        element_of = rank[inverse.reshape(-1)]
        rep = patches[np.sort(first)]
    else:
        element_of = np.zeros(0, np.int64)
        rep = np.zeros(0, np.int64)
    E = rep.size
    e_area = np.bincount(element_of, weights=a[patches], minlength=E)
    e_contact = np.bincount(element_of, weights=a[patches] * n[patches], minlength=E) \
        / cost.area_rate
    e_passes = n[rep]
    pose_cover = C[:, rep]                                      # (M, E)

    # options: (pose j, level L) for each pass count L some element of pose j needs
    opt_pose, opt_level, opt_cover = [], [], []
    for L in np.unique(e_passes):
        has = np.flatnonzero((pose_cover & (e_passes == L)).any(axis=1))
        opt_pose.append(has)
        opt_level.append(np.full(has.size, L, dtype=np.int64))
        opt_cover.append(pose_cover[has] & (e_passes <= L))
    opt_pose = np.concatenate(opt_pose) if opt_pose else np.zeros(0, np.int64)
    opt_level = np.concatenate(opt_level) if opt_level else np.zeros(0, np.int64)
    opt_cover = np.concatenate(opt_cover) if opt_cover else np.zeros((0, E), dtype=bool)
    order = np.lexsort((opt_level, opt_pose))                   # by pose, then level
    opt_pose, opt_level, opt_cover = opt_pose[order], opt_level[order], opt_cover[order]
    opt_cost = ts[opt_pose] + cost.reposition_time * opt_level if opt_pose.size \
        else np.zeros(0)
    if drop_dominated and opt_pose.size:
        keep = np.sort(non_dominated(opt_cover, opt_cost))
        opt_pose, opt_level, opt_cover, opt_cost = (opt_pose[keep], opt_level[keep],
                                                    opt_cover[keep], opt_cost[keep])
    return CoverProblem(
        patches=patches, element_of=np.asarray(element_of, np.int64),
        element_area=e_area, element_contact=e_contact,
        element_passes=np.asarray(e_passes, np.int64), option_pose=opt_pose,
        option_level=opt_level, option_cost=np.asarray(opt_cost, np.float64),
        option_cover=opt_cover, pose_setup_time=ts,
        reposition_time=cost.reposition_time,
        contact_total=float(e_contact.sum()), uncoverable=uncoverable, n_poses=M)


def _required_elements(option_cover: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(E,) bool: elements whose option set is minimal (contains no other element's set).

    Element e with options(e') within options(e) is covered whenever e' is, so it is implied.
    """
    V, E = option_cover.shape
    req = np.zeros(E, dtype=bool)
    if E == 0:
        return req
    # options(e') within options(e)  <=>  not-options(e) within not-options(e')
    req[non_dominated(~option_cover.T)] = True
    if not req.any():        # every element has every option: one of them is enough
        req[0] = True
    return req


def restrict(pb: CoverProblem, elements: ArrayLike, widths: ArrayLike | None = None
             ) -> tuple[CoverProblem, NDArray[np.int64]]:
    """The problem over a subset of elements, with the options dominated there removed.

    Its optimum is a lower bound of ``pb``'s (fewer constraints, and a dominated option can be
    swapped for its dominator); a plan of it covering every element of ``pb`` is optimal for
    ``pb`` too. Of options identical on the subset, the one covering most of ``pb`` is kept.

    Args:
        widths: (V,) elements each option covers in ``pb`` (computed if not given).

    Returns:
        (the restricted problem, (V',) indices of its options in ``pb``).
    """
    el = np.unique(np.asarray(elements, dtype=np.int64))
    sub = pb.option_cover[:, el]
    width = pb.option_cover.sum(axis=1) if widths is None else np.asarray(widths)
    order = np.argsort(-width, kind='stable')                   # widest first on ties
    keep = order[non_dominated(sub[order], pb.option_cost[order])]
    keep = np.sort(keep)
    contact = pb.element_contact[el]
    restricted = CoverProblem(
        patches=np.zeros(0, np.int64), element_of=np.zeros(0, np.int64),
        element_area=pb.element_area[el], element_contact=contact,
        element_passes=pb.element_passes[el], option_pose=pb.option_pose[keep],
        option_level=pb.option_level[keep], option_cost=pb.option_cost[keep],
        option_cover=np.ascontiguousarray(sub[keep]), pose_setup_time=pb.pose_setup_time,
        reposition_time=pb.reposition_time, contact_total=float(contact.sum()),
        uncoverable=np.zeros(0, np.int64), n_poses=pb.n_poses)
    return restricted, keep
