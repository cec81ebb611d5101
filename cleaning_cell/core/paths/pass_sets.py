"""Which patches each cleaning pass of a setup covers (§VI): pass k cleans the patches needing at
least k passes (passes 1, 2, 3 over patches needing 1, 2, 3 cover {p1,p2,p3}, {p2,p3}, {p3}).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class SetupPatches:
    """The patches a plan assigns to one setup.

    Attributes:
        setup_index: index of the setup in the plan (execution order), 0-based.
        patch_ids: (P,) int64 triangle ids, sorted ascending.
        passes: (P,) int64 passes each patch still needs (>= 1).
    """

    setup_index: int
    patch_ids: NDArray[np.int64]
    passes: NDArray[np.int64]

    @property
    def max_passes(self) -> int:
        """N_m: the number of passes (trajectories) this setup needs (0 if it has no patches)."""
        return int(self.passes.max()) if self.passes.size else 0

    def pass_patches(self, pass_number: int) -> NDArray[np.int64]:
        """(Q,) sorted ids of the patches pass ``pass_number`` (1-based) covers."""
        return patches_for_pass(self.patch_ids, self.passes, pass_number)


def _ids_passes(patch_ids: ArrayLike, passes: ArrayLike) -> tuple[NDArray, NDArray]:
    ids = np.asarray(patch_ids)
    n = np.asarray(passes)
    if ids.ndim != 1 or n.ndim != 1 or ids.shape != n.shape:
        raise ValueError(f'patch_ids and passes must be (P,) arrays of one length, got shapes '
                         f'{ids.shape} and {n.shape}')
    for name, a in (('patch_ids', ids), ('passes', n)):
        if a.size and not np.issubdtype(a.dtype, np.integer):
            if not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
                raise ValueError(f'{name} must be integers, got {a[:5].tolist()}...')
    ids, n = ids.astype(np.int64), n.astype(np.int64)
    if ids.size and ids.min() < 0:
        raise ValueError(f'patch_ids must be >= 0, got {int(ids.min())}')
    if n.size and n.min() < 0:
        bad = int(np.flatnonzero(n < 0)[0])
        raise ValueError(f'passes must be >= 0, got {int(n[bad])} for patch {int(ids[bad])}')
    uniq, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        raise ValueError(f'patch id {int(uniq[counts > 1][0])} appears more than once')
    return ids, n


def patches_for_pass(patch_ids: ArrayLike, passes: ArrayLike, pass_number: int
                     ) -> NDArray[np.int64]:
    """(Q,) sorted ids of the patches needing at least ``pass_number`` passes.

    Args:
        patch_ids: (P,) int triangle ids (unique, >= 0).
        passes: (P,) int passes needed per patch (0 = clean).
        pass_number: k, 1-based.

    Raises:
        ValueError: shapes differ, ids repeat, negative values, or ``pass_number`` < 1.
    """
    ids, n = _ids_passes(patch_ids, passes)
    if isinstance(pass_number, bool) or int(pass_number) != pass_number or pass_number < 1:
        raise ValueError(f'pass_number must be an integer >= 1 (passes are 1-based), '
                         f'got {pass_number!r}')
    return np.sort(ids[n >= int(pass_number)])


def pass_patch_sets(patch_ids: ArrayLike, passes: ArrayLike) -> list[NDArray[np.int64]]:
    """The patch sets of passes 1..N_m: element k - 1 holds the ids needing >= k passes (sorted).

    The sets are nested (each contains the next) and N_m = max(passes) (empty list if 0).
    """
    ids, n = _ids_passes(patch_ids, passes)
    top = int(n.max()) if n.size else 0
    return [np.sort(ids[n >= k]) for k in range(1, top + 1)]


def setups_from_assignment(triangle_id: ArrayLike, setup_index: ArrayLike, passes: ArrayLike
                           ) -> tuple[dict[int, SetupPatches], NDArray[np.int64]]:
    """Group a plan's per-triangle assignment into setups.

    Args:
        triangle_id: (T,) int triangle ids; setup_index: (T,) int setup per triangle (-1 =
            uncoverable); passes: (T,) int passes needed (0 = clean, dropped).

    Returns:
        ({setup index: SetupPatches}, (U,) sorted ids of uncoverable triangles that need passes).
    """
    ids, n = _ids_passes(triangle_id, passes)
    s = np.asarray(setup_index)
    if s.shape != ids.shape:
        raise ValueError(f'setup_index must have shape {ids.shape}, got {s.shape}')
    s = s.astype(np.int64)
    need = n > 0
    uncoverable = np.sort(ids[need & (s < 0)])
    setups: dict[int, SetupPatches] = {}
    for k in np.unique(s[need & (s >= 0)]):
        sel = need & (s == k)
        order = np.argsort(ids[sel])
        setups[int(k)] = SetupPatches(int(k), ids[sel][order], n[sel][order])
    return setups, uncoverable
