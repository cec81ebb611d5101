"""Values two config files both state must agree (each file is read by a different layer)."""
import pytest

from cleaning_cell.config import load_config

PAIRS = [
    # the planner's cost model sweeps at the speed the cell's contact paths are driven at
    (('planner.yaml', 'setup_planner.ros__parameters', 'cost.tool_speed'),
     ('process.yaml', None, 'process.speed')),
    # the trajectory's retreat between contact segments is the sim's approach/retract distance
    (('trajectory.yaml', None, 'motion.clearance'),
     ('sim.yaml', None, 'contact.approach_distance')),
]


def _value(file, section, field):
    cfg = load_config(file)
    if section:
        cfg = cfg.section(section)
    assert cfg.has(field), f'{file}: field {field!r} missing'
    return cfg.get(field)


@pytest.mark.parametrize('a,b', PAIRS, ids=[f'{a[2]}={b[2]}' for a, b in PAIRS])
def test_shared_values_agree(a, b):
    va, vb = _value(*a), _value(*b)
    assert va == pytest.approx(vb), f'{a[0]} {a[2]} = {va} but {b[0]} {b[2]} = {vb}'
