"""The lifts into and out of contact (issue 11): the pass planner keeps only contact pieces with
a lift ``clearance`` back along the tool axis above their first and last poses, on the same IK
branch as the contact (the driver tracks the contact from where the lift left the arm; a lift
2.1 rad away ran the contact on a branch nobody checked, and the arm hit the part)."""

import numpy as np
import pytest

from cleaning_cell.configured import load_robot, pass_planner, settings_from_config, stain_for
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.paths.pass_planner import LIFT_BRANCH
from cleaning_cell.core.paths.pass_sets import pass_patch_sets

T_BOWL = make_transform((0.0, -0.05, 0.25))


@pytest.fixture(scope='module')
def planned():
    mesh = make_surface('demo_bowl')
    stain = stain_for('demo_bowl', mesh)
    ids = np.flatnonzero(stain > 0)
    planner = pass_planner(mesh, load_robot('cleaner'), settings_from_config())
    return planner, planner.plan_pass(T_BOWL, pass_patch_sets(ids, stain[ids])[1], 2,
                                      holder=None)


def test_every_contact_has_a_lift_on_its_branch_at_both_ends(planned):
    planner, plan = planned
    clearance = planner.settings.clearance
    assert plan.contacts
    for m in plan.contacts:
        for k in (0, len(m.q) - 1):
            q_up, found = planner.lift_joints(m.T_world_tool[k], m.q[k])
            assert found
            assert np.abs(q_up - m.q[k]).max() <= LIFT_BRANCH
            T_up = planner.cleaner.fk_world(q_up)
            want = m.T_world_tool[k][:3, 3] - clearance * m.T_world_tool[k][:3, 2]
            assert np.linalg.norm(T_up[:3, 3] - want) < 1e-3
            assert T_up[:3, 2] @ m.T_world_tool[k][:3, 2] > np.cos(np.radians(1.0))


def test_a_lift_on_another_branch_does_not_count(planned, monkeypatch):
    planner, plan = planned
    m = plan.contacts[0]
    q_up, found = planner.lift_joints(m.T_world_tool[0], m.q[0])
    assert found
    far = q_up.copy()
    far[0] += 2.1                  # the same pose (pretended) on a branch 2.1 rad away
    monkeypatch.setattr(planner._lift_ik, 'solve',
                        lambda T, seed, iterations=None: (far, 0.0, 0.0, True))
    assert planner.lift_joints(m.T_world_tool[0], m.q[0]) == (pytest.approx(far), False)
    # and then no piece keeps that end: the whole piece has no lift
    assert planner.lift_range(m.T_world_tool, m.q) == (0, 0)


def test_a_piece_without_a_lift_at_its_start_is_trimmed(planned, monkeypatch):
    planner, plan = planned
    m = max(plan.contacts, key=lambda c: len(c.q))
    n = len(m.q)
    real = planner.lift_joints
    blocked = {tuple(np.round(m.T_world_tool[0][:3, 3], 9))}

    def lift(T, q, *a, **k):
        if tuple(np.round(T[:3, 3], 9)) in blocked:
            return q, False
        return real(T, q, *a, **k)
    monkeypatch.setattr(planner, 'lift_joints', lift)
    assert planner.lift_range(m.T_world_tool, m.q) == (1, n)
