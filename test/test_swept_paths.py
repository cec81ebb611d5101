"""What the tool swept in a pass (executor -> trajectory/result ``swept_patch_ids`` -> the
stain memory): only contact segments the driver ran to their end count, in the part frame,
and their footprint covers the pass's target."""
import numpy as np
from test_lift import planned  # noqa: F401 - the module fixture: a planned pass on demo_bowl

from cleaning_cell.core.geometry.transforms import apply, invert
from cleaning_cell.core.job.executor import PassExecutor
from cleaning_cell.core.job.ports import CommandResult


class ScriptedArms:
    """Arms that go where they are sent; the contact segments listed in ``refuse`` (0-based,
    in order) are refused by 'the driver'."""

    def __init__(self, q: dict, refuse: set[int]):
        self.q = {a: np.asarray(v, float) for a, v in q.items()}
        self.refuse = refuse
        self.contacts = 0

    def joint_positions(self, arm):
        return self.q[arm].copy()

    def move_joints(self, arm, times, positions):
        self.q[arm] = np.asarray(positions, float)[-1]
        return CommandResult('succeeded', duration=float(times[-1]))

    def contact_path(self, times, poses, process):
        k, self.contacts = self.contacts, self.contacts + 1
        if k in self.refuse:
            return CommandResult('refused', 'tool side touches part (scripted)')
        return CommandResult('succeeded', duration=float(times[-1]),
                             values={'contact_time': float(times[-1])})

    def stop(self):
        return ''


def test_only_segments_run_to_their_end_count_as_swept(planned):  # noqa: F811
    planner, plan = planned
    assert len(plan.contacts) >= 2
    arms = ScriptedArms({'cleaner': planner.cleaner.home, 'holder': np.zeros(7)}, refuse={1})
    out = PassExecutor(arms, planner).run(plan, planner.process)
    ran = [c for c in out.commands if c.kind == 'contact']
    assert [c.outcome for c in ran][:2] == ['succeeded', 'refused'], [c.outcome for c in ran]
    assert len(out.swept_paths) == sum(c.outcome == 'succeeded' for c in ran)
    # the first swept path is the first contact's commanded TCP positions, in the part frame
    m = plan.contacts[0]
    want = apply(invert(plan.T_world_part), m.T_world_tool[:, :3, 3])
    got = out.swept_paths[0]
    assert got.shape[1] == 3 and np.allclose(got, want[:len(got)], atol=1e-9)
    assert 'swept_paths' not in out.as_dict()                 # the state file stays JSON
    # the refused segment's triangles are not swept unless a neighbour's footprint covers them
    all_ids = planner.swept_ids([apply(invert(plan.T_world_part), c.T_world_tool[:, :3, 3])
                                 for c in plan.contacts])
    swept = planner.swept_ids(out.swept_paths)
    assert set(swept) < set(all_ids)
    assert np.isin(plan.target_ids, all_ids).mean() > 0.95    # the whole plan covers its target
