"""Pass sets (§VI): pass k covers exactly the patches needing at least k passes."""
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cleaning_cell.core.paths.pass_sets import (
    pass_patch_sets,
    patches_for_pass,
    setups_from_assignment,
)


def test_paper_example_three_patches():
    # §VI: p1, p2, p3 need 1, 2, 3 passes -> {p1,p2,p3}, {p2,p3}, {p3}
    sets = pass_patch_sets([11, 22, 33], [1, 2, 3])
    assert len(sets) == 3
    assert_array_equal(sets[0], [11, 22, 33])
    assert_array_equal(sets[1], [22, 33])
    assert_array_equal(sets[2], [33])


def test_sets_are_nested_sorted_and_count_max_passes():
    rng = np.random.default_rng(4)
    ids = rng.permutation(500)[:200]
    passes = rng.integers(0, 4, size=200)
    sets = pass_patch_sets(ids, passes)
    assert len(sets) == passes.max()
    for k, s in enumerate(sets, start=1):
        assert_array_equal(s, np.sort(ids[passes >= k]))
        assert np.all(np.diff(s) > 0)
        if k > 1:
            assert set(s) <= set(sets[k - 2])
    # clean patches (0 passes) are in no pass
    assert not set(ids[passes == 0]) & set(sets[0])


def test_patches_for_pass_matches_sets_and_beyond_max_is_empty():
    ids, passes = np.array([5, 3, 9, 1]), np.array([2, 1, 3, 2])
    assert_array_equal(patches_for_pass(ids, passes, 2), [1, 5, 9])
    assert patches_for_pass(ids, passes, 4).size == 0


@pytest.mark.parametrize('k', [0, -1, 1.5, True])
def test_pass_number_must_be_one_based_integer(k):
    with pytest.raises(ValueError, match='pass_number must be an integer >= 1'):
        patches_for_pass([1, 2], [1, 1], k)


def test_bad_inputs_named():
    with pytest.raises(ValueError, match=r'same length|one length'):
        pass_patch_sets([1, 2, 3], [1, 2])
    with pytest.raises(ValueError, match='patch id 2 appears more than once'):
        pass_patch_sets([1, 2, 2], [1, 1, 1])
    with pytest.raises(ValueError, match='passes must be >= 0, got -2 for patch 7'):
        pass_patch_sets([7], [-2])
    with pytest.raises(ValueError, match='patch_ids must be integers'):
        pass_patch_sets([1.5], [1])


def test_setups_from_assignment_groups_and_reports_uncoverable():
    tri = np.array([10, 11, 12, 13, 14, 15], np.uint32)
    setup = np.array([1, 0, 1, -1, 0, 1], np.int32)
    passes = np.array([2, 1, 0, 3, 3, 1], np.uint8)
    setups, uncoverable = setups_from_assignment(tri, setup, passes)
    assert sorted(setups) == [0, 1]
    assert_array_equal(setups[0].patch_ids, [11, 14])
    assert_array_equal(setups[0].passes, [1, 3])
    assert setups[0].max_passes == 3
    assert_array_equal(setups[0].pass_patches(2), [14])
    assert_array_equal(setups[1].patch_ids, [10, 15])     # 12 needs no pass: dropped
    assert_array_equal(uncoverable, [13])
