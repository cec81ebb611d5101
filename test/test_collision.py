"""CellCollision (pinocchio GeometryModel + coal) against the PyBullet sim's collision verdicts."""
import time

import numpy as np
import pytest
from meshes import flat_grid

from cleaning_cell.config import load_config
from cleaning_cell.configured import load_robot
from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.motion.collision import ALLOWED_PAIRS, CONTACT_PAIRS
from cleaning_cell.settings.motion import cell_collision
from cleaning_cell.settings.sim import sim_world

CELL = load_config('cell.yaml')
Q_HOLDER = np.array(CELL.get('robots.holder.home'))
Q_CLEANER = np.array(CELL.get('robots.cleaner.home'))


def dish() -> PartMesh:
    """A small shallow dish (24 x 20 cm, 240 triangles) in the part frame, opening +z."""
    g = flat_grid(12, 10, 0.02)
    V = g.vertices.copy()
    V[:, 2] = 2.0 * (V[:, 0] ** 2 + V[:, 1] ** 2)
    return PartMesh(V, g.faces, 'dish')


@pytest.fixture(scope='module')
def mesh():
    return dish()


@pytest.fixture(scope='module')
def cc(mesh):
    return cell_collision(CELL, mesh.vertices, mesh.faces)


def self_pair(name: str) -> bool:
    """'holder link_3 / holder link_5': a self-collision (the sim does not check those)."""
    a, b = name.split(' / ')
    return a.split()[0] == b.split()[0] and a.split()[0] in ('holder', 'cleaner')


def test_allowed_pairs_table():
    names = {' / '.join(sorted(p)) for p in ALLOWED_PAIRS}
    assert 'holder link_6 / part' in names and 'holder link_7 / part' in names
    assert 'cleaner link_7 / tool tip' in names and 'cleaner link_6 / tool shank' in names
    assert 'cleaner link_0 / table' in names and 'holder link_1 / table' in names
    assert 'holder link_2 / holder link_3' in names
    assert 'holder link_5 / part' not in names and 'part / tool tip' not in names
    assert {' / '.join(sorted(p)) for p in CONTACT_PAIRS} == {'part / tool tip'}


def test_links_two_apart_never_touch():
    """Why ALLOWED_PAIRS holds links two apart: their URDF meshes (not the hulls) stay apart
    within the joint limits."""
    import os

    import coal
    import pinocchio as pin

    from cleaning_cell.core.kinematics.robots import iiwa_urdf_path

    urdf = iiwa_urdf_path()
    model = pin.buildModelFromUrdf(urdf)
    geom = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION,
                                 package_dirs=[os.path.dirname(urdf)])
    data, gdata = model.createData(), pin.GeometryData(geom)
    rng = np.random.default_rng(2)
    worst = np.inf
    for _ in range(300):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        q[5] = rng.choice([-1, 1]) * rng.uniform(1.8, model.upperPositionLimit[5])  # joint 6
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, geom, gdata)
        for a in range(6):
            ga, gb = geom.geometryObjects[a], geom.geometryObjects[a + 2]
            worst = min(worst, coal.distance(ga.geometry, gdata.oMg[a], gb.geometry,
                                             gdata.oMg[a + 2], coal.DistanceRequest(),
                                             coal.DistanceResult()))
    assert worst > 0.02, worst


def test_home_is_clear(cc):
    assert cc.collisions(Q_HOLDER, Q_CLEANER) == []
    assert cc.is_valid(Q_HOLDER, Q_CLEANER)
    assert cc.clearance(Q_HOLDER, Q_CLEANER) > 0.01


def test_names_and_table(cc):
    q = np.zeros(7)
    q[1] = 2.0  # stretched out, shoulder down: the wrist and the part into the table
    hits = cc.collisions(q, Q_CLEANER)
    assert 'holder link_7 / table' in hits and 'table / part' in hits, hits
    assert not cc.is_valid(q, Q_CLEANER)


def tool_on_part(cc, mesh, depth: float):
    """Cleaner configuration with the tool face ``depth`` m into the part's lowest point
    (tool axis along -z of the part), by damped least squares on the tool face position."""
    T_part = cc.tcp_world('holder', Q_HOLDER) @ cc.T_flange_part
    target = T_part[:3, 3] + T_part[:3, :3] @ np.array([0.0, 0.0, -depth])
    axis = -T_part[:3, 2]
    arm = load_robot('cleaner', CELL)
    q = Q_CLEANER.copy()
    for _ in range(300):
        T = arm.fk_world(q)
        e = np.concatenate([target - T[:3, 3], np.cross(T[:3, 2], axis)])
        if np.linalg.norm(e) < 1e-6:
            break
        J = arm.jacobian(q)
        J = np.vstack([arm.T_world_base[:3, :3] @ J[:3], arm.T_world_base[:3, :3] @ J[3:]])
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
    assert np.linalg.norm(arm.fk_world(q)[:3, 3] - target) < 1e-4
    return q


def test_tool_face_contact(cc, mesh):
    q = tool_on_part(cc, mesh, 0.002)  # 2 mm into the part: the tip only
    assert 'part / tool tip' in [' / '.join(sorted(h.split(' / '))) for h in
                                 cc.collisions(Q_HOLDER, q)]
    assert not cc.is_valid(Q_HOLDER, q)
    assert cc.is_valid(Q_HOLDER, q, tool_contact=True), cc.collisions(Q_HOLDER, q, True)
    deep = tool_on_part(cc, mesh, 0.02)  # 2 cm in: the shank touches too
    assert not cc.is_valid(Q_HOLDER, deep, tool_contact=True)
    assert any('tool shank' in h for h in cc.collisions(Q_HOLDER, deep, tool_contact=True))


def test_set_grasp_moves_the_part(mesh):
    c = cell_collision(CELL, mesh.vertices, mesh.faces)
    q = tool_on_part(c, mesh, 0.002)
    assert not c.is_valid(Q_HOLDER, q)
    c.set_grasp(make_transform([0.0, 0.0, 0.09], [0.0, 0.0, 0.0]) @ make_transform(
        [0.0, 0.0, -0.05]))  # part 5 cm toward the flange
    assert c.is_valid(Q_HOLDER, q)


def test_path_valid(cc, mesh):
    q_in = tool_on_part(cc, mesh, 0.002)
    q_out = Q_CLEANER
    Q = np.array([q_in, q_out])
    ok, i, reason = cc.path_valid('cleaner', Q, Q_HOLDER)
    assert not ok and i == 0 and 'tool tip' in reason
    ok, i, reason = cc.path_valid('cleaner', Q, Q_HOLDER, tool_contact_first=0.05)
    assert ok, reason
    samples, seg, travel = cc.sample_path('cleaner', Q, 0.01)
    tcp = np.array([cc.tcp_world('cleaner', q)[:3, 3] for q in samples])
    assert np.linalg.norm(np.diff(tcp, axis=0), axis=1).max() <= 0.01
    assert np.allclose(samples[0], q_in) and np.allclose(samples[-1], q_out)
    assert travel[-1] >= np.linalg.norm(tcp[-1] - tcp[0])
    # holder: the part's bounding sphere bounds the sampling
    Qh = np.array([Q_HOLDER, Q_HOLDER + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])])
    samples, _, _ = cc.sample_path('holder', Qh, 0.01)
    assert len(samples) - 1 >= cc.part_radius * 1.0 / 0.01
    # joint limits
    bad = Q_HOLDER.copy()
    bad[0] = 4.0
    ok, i, reason = cc.path_valid('holder', np.array([Q_HOLDER, bad]), Q_CLEANER)
    assert not ok and i == 1 and 'joint 1' in reason


def agreement(c, cm, world, n, seed):
    """(fraction agreeing, configurations clear by >= 1 cm in c that collide in the sim)."""
    rng = np.random.default_rng(seed)
    agree, bad = 0, []
    for _ in range(n):
        qh = np.clip(Q_HOLDER + rng.normal(0, 0.8, 7), c.lower['holder'], c.upper['holder'])
        qc = np.clip(Q_CLEANER + rng.normal(0, 0.8, 7), c.lower['cleaner'], c.upper['cleaner'])
        ours = [h for h in c.collisions(qh, qc) if not self_pair(h)]
        world.set_joints('holder', qh)
        world.set_joints('cleaner', qc)
        world.sync_attached()
        sim = world.collisions(False, 0.006)
        agree += (not ours) == (not sim)
        if sim and not [h for h in cm.collisions(qh, qc) if not self_pair(h)]:
            bad.append((qh, qc, sim))
    return agree / n, bad


@pytest.mark.parametrize('part', ['dish', pytest.param('demo_bowl', marks=pytest.mark.slow)])
def test_agrees_with_sim(part):

    if part == 'dish':
        m, n = dish(), 300
    else:
        from cleaning_cell.configured import build_part

        m, n = build_part('demo_bowl').mesh, 300
    c = cell_collision(CELL, m.vertices, m.faces)
    cm = cell_collision(CELL, m.vertices, m.faces, margin=0.01)
    world = sim_world(CELL, load_config('sim.yaml'), m.vertices, m.faces, np.zeros(len(m.faces)))
    try:
        rate, bad = agreement(c, cm, world, n, seed=1)
    finally:
        world.close()
    assert rate >= 0.97, rate
    assert not bad, bad[:3]


def test_broad_phase_matches_pairwise(cc, mesh):
    rng = np.random.default_rng(4)
    n = 0
    for margin in (0.0, 0.005, 0.02):
        for _ in range(150):
            qh = np.clip(Q_HOLDER + rng.normal(0, 0.5, 7), cc.lower['holder'], cc.upper['holder'])
            qc = np.clip(Q_CLEANER + rng.normal(0, 0.5, 7), cc.lower['cleaner'],
                         cc.upper['cleaner'])
            for contact in (False, True):
                fast = cc.is_valid(qh, qc, contact, margin)
                assert fast == cc.is_valid_pairwise(qh, qc, contact, margin), (qh, qc)
                assert fast == (not cc.collisions(qh, qc, contact, margin))
                n += not fast
                for arm in ('holder', 'cleaner'):  # only the pairs that arm's motion changes
                    hits = cc.collisions(qh, qc, contact, margin, moving=arm)
                    assert cc.is_valid(qh, qc, contact, margin, arm) == (not hits)
                    assert set(hits) <= set(cc.collisions(qh, qc, contact, margin))
                    own = ('cleaner', 'tool') if arm == 'cleaner' else ('holder', 'part')
                    for h in cc.collisions(qh, qc, contact, margin):
                        assert (h in hits) == any(w in h for w in own), (arm, h)
    assert 50 < n < 850  # both verdicts occur
    q = tool_on_part(cc, mesh, 0.002)
    assert not cc.is_valid(Q_HOLDER, q) and cc.is_valid(Q_HOLDER, q, tool_contact=True)


def test_is_valid_time(cc):
    ts = []
    for _ in range(300):
        t = time.perf_counter()
        cc.is_valid(Q_HOLDER, Q_CLEANER)
        ts.append(time.perf_counter() - t)
    med = float(np.median(ts))
    print(f'is_valid median {med * 1e6:.0f} us')
    assert med < 2e-3


def test_setup_planners_contact_check_uses_the_holders_target_and_the_model(cc, mesh):
    """make_contact_check: per cleaner q, clear with the tool face on the part allowed, for the
    holder where it presents the part at T_world_part; the exact check's wrapper keeps a
    reached point only when its IK solution passes."""
    from cleaning_cell.core.paths.joint_path import holder_joint_target
    from cleaning_cell.core.setups.setup_planning import CollisionCheckedReach, make_contact_check

    holder = load_robot('holder', CELL)
    T_part = cc.tcp_world('holder', Q_HOLDER) @ cc.T_flange_part   # where home presents it
    target = holder_joint_target(holder, T_part, cc.T_flange_part)
    assert target.success and np.abs(target.q - Q_HOLDER).max() < 1e-3
    check = make_contact_check(holder, cc.T_flange_part, cc, 0.002)
    touching = tool_on_part(cc, mesh, 0.002)              # the tool face on the part: allowed
    shank = tool_on_part(cc, mesh, 0.02)                  # the shank in the part: not
    assert check(T_part, np.stack([Q_CLEANER, touching, shank])).tolist() == [True, True, False]
    far = T_part.copy()
    far[:3, 3] += [3.0, 0.0, 0.0]                         # the holder cannot present it there
    assert check(far, Q_CLEANER[None]).tolist() == [False]

    class Exact:                                          # two points reached, one not
        last_q = np.stack([touching, np.full(7, np.nan), shank])

        def check(self, points, axes):
            return np.array([True, False, True])
    reach = CollisionCheckedReach(Exact(), check)
    reach.T_world_part = T_part
    assert reach.check(np.zeros((3, 3)), np.zeros((3, 3))).tolist() == [True, False, False]
