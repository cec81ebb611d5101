"""The sim camera: the depth cloud lies on the part and the table within 3 sigma of the configured
noise, the noise is seeded, and the rendered colour under a triangle follows its stain."""
import numpy as np
import open3d as o3d
import pytest

from cleaning_cell.configured import sim_cell_from_passes
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import apply, invert
from cleaning_cell.core.perception.camera_model import project
from cleaning_cell.sim.camera import Camera
from cleaning_cell.sim.stain_texture import StainTexture

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def cell():
    mesh = make_surface('demo_bowl')
    c = mesh.face_centroids
    passes = np.where(c[:, 0] > 0.05, 3, np.where(c[:, 0] < -0.05, 1, 0))
    cell = sim_cell_from_passes(mesh.vertices, mesh.faces, passes)
    yield cell
    cell.close()


def world_points(cell, frame):
    cam = cell.camera.model
    return apply(cam.T_world_camera, frame.points.reshape(-1, 3)).reshape(frame.points.shape)


def part_distance(cell, points_world):
    V = apply(cell.part_pose(), cell.world.vertices)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(V.astype(np.float32), cell.world.faces.astype(np.uint32))
    return scene.compute_distance(o3d.core.Tensor(points_world.astype(np.float32))).numpy()


def test_cloud_lies_on_part_and_table_within_three_sigma(cell):
    frame = cell.capture()
    cam = cell.camera.model
    P = world_points(cell, frame)
    z = frame.depth.astype(float)
    sigma = cell.camera.sigma_at_1m * z ** 2
    assert cell.camera.sigma_at_1m > 0
    for body, dist in ((cell.world.part, None), (cell.world.table, None)):
        mask = (frame.segmentation == body) & np.isfinite(z)
        assert mask.sum() > 2000, body
        pts = P[mask]
        dist = (part_distance(cell, pts) if body == cell.world.part
                else np.abs(pts[:, 2]))           # the table top is the plane z = 0
        within = dist <= 3.0 * sigma[mask] + 5e-4
        assert within.mean() > 0.99, (body, within.mean())
        assert np.median(dist) < 1.5 * np.median(sigma[mask])
    # and without noise, exactly on them (the projection matches the renderer)
    _, depth, seg = cell.camera.render(cell.world.client)
    from cleaning_cell.core.perception.camera_model import backproject  # noqa: PLC0415

    clean = apply(cam.T_world_camera, backproject(cam, depth).reshape(-1, 3)).reshape(P.shape)
    m = (seg == cell.world.part) & np.isfinite(depth)
    assert np.percentile(part_distance(cell, clean[m]), 99) < 1e-3
    m = (seg == cell.world.table) & np.isfinite(depth)
    assert np.percentile(np.abs(clean[m][:, 2]), 99) < 1e-3


def test_depth_noise_grows_with_depth_and_is_seeded(cell):
    _, depth, _ = cell.camera.render(cell.world.client)
    a = Camera(cell.camera.model, 0.002, seed=3)
    b = Camera(cell.camera.model, 0.002, seed=3)
    da, db = a.capture(cell.world.client).depth, b.capture(cell.world.client).depth
    np.testing.assert_array_equal(da, db)
    ok = np.isfinite(depth)
    err = (da[ok] - depth[ok]) / (0.002 * depth[ok].astype(float) ** 2)
    assert abs(err.std() - 1.0) < 0.05 and abs(err.mean()) < 0.05
    assert np.isnan(da[~ok]).all()


def test_frame_noise_depends_on_the_sim_time_not_on_earlier_frames(cell):
    """The driver renders on a wall-clock timer as well as on request: the frame at a given
    simulated instant must not depend on how many frames came before it."""
    a = Camera(cell.camera.model, 0.002, seed=3)
    b = Camera(cell.camera.model, 0.002, seed=3)
    for _ in range(3):
        b.capture(cell.world.client, 1.0)
    np.testing.assert_array_equal(a.capture(cell.world.client, 2.5).depth,
                                  b.capture(cell.world.client, 2.5).depth)
    d1, d2 = a.capture(cell.world.client, 1.0).depth, a.capture(cell.world.client, 2.5).depth
    ok = np.isfinite(d1)
    assert (d1[ok] != d2[ok]).mean() > 0.9              # another instant, other noise


def test_colour_under_a_triangle_follows_its_stain(cell):
    frame = cell.capture()
    cam = cell.camera.model
    T = cell.part_pose()
    c = apply(T, cell.stain.centroids)
    uv, _ = project(cam, apply(invert(cam.T_world_camera), c))
    uv = np.rint(uv).astype(int)
    inside = ((uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0)
              & (uv[:, 1] < cam.height))
    ids = np.flatnonzero(inside)
    ids = ids[frame.segmentation[uv[ids, 1], uv[ids, 0]] == cell.world.part]
    layers = np.rint(cell.thickness() / cell.layer_thickness).astype(int)
    red = frame.rgb[uv[ids, 1], uv[ids, 0], 0].astype(float)
    means = [np.median(red[layers[ids] == k]) for k in (0, 1, 3)]
    assert means[0] > means[1] > means[2]
    tex = cell.world.texture
    h = cell.stain.thickness
    saved = h.copy()
    clean = ids[layers[ids] == 0]
    try:
        for k in (1, 3, 0.5):     # same triangles, same light: only the stain differs
            h[clean] = k * cell.layer_thickness
            cell.stain.version += 1
            f2 = cell.capture()
            ratio = (f2.rgb[uv[clean, 1], uv[clean, 0], 0].astype(float)
                     / frame.rgb[uv[clean, 1], uv[clean, 0], 0])
            assert np.median(ratio) == pytest.approx(tex.darkening[0] ** k, abs=0.03), k
        h[layers == 3] = 0.0      # clean the 3-layer region: the camera shows it clean
        h[clean] = 0.0
        cell.stain.version += 1
        f3 = cell.capture()
        was3 = ids[layers[ids] == 3]
        ratio = (f3.rgb[uv[was3, 1], uv[was3, 0], 0].astype(float)
                 / frame.rgb[uv[was3, 1], uv[was3, 0], 0])
        assert np.median(ratio) == pytest.approx(tex.darkening[0] ** -3, rel=0.1)
    finally:
        h[:] = saved
        cell.stain.version += 1


def test_texture_atlas_gives_every_triangle_its_own_texel():
    tex = StainTexture(10, [200, 200, 200], [0.5, 0.5, 0.5], 1e-5)
    uv = tex.face_uvs()
    cells = {(int(u * tex.side), int((1 - v) * tex.side)) for u, v in uv}
    assert len(cells) == 10
    cols = tex.colors(np.array([0, 1e-5, 2e-5, 0, 0, 0, 0, 0, 0, 3e-5]))
    np.testing.assert_array_equal(cols[:3, 0], [200, 100, 50])
    assert cols[9, 0] == 25
    atlas = tex.atlas(np.zeros(10))
    assert atlas.shape == (tex.side, tex.side, 3)
    with pytest.raises(ValueError, match=r'thickness: expected \(10,\)'):
        tex.colors(np.zeros(3))
