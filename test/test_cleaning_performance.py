"""Cleaning performance C_p = (C0 - C1) / (Ih Iw) (§VII) and the stained area from triangles."""
from __future__ import annotations

import numpy as np
import pytest
from render_scene import blob_stain, facing_pose, make_bowl, render_scene

from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.transforms import invert
from cleaning_cell.core.perception.cleaning_performance import (
    cleaning_performance,
    stain_image_from_triangles,
    stained_area,
)
from cleaning_cell.core.perception.localisation import part_model
from cleaning_cell.core.perception.stain_segmentation import segment_stain
from cleaning_cell.core.perception.triangle_passes import stain_from_frame, view_part


def test_cp_counts_stain_pixels_in_the_region_bounding_box():
    before = np.zeros((10, 12), bool)
    after = np.zeros((10, 12), bool)
    region = np.zeros((10, 12), bool)
    region[2:7, 3:11] = True                 # 5 x 8 box
    region[4, 3] = False                     # a hole does not change the box
    before[2:5, 3:7] = True                  # 12 pixels, one of them outside the region
    after[2:3, 3:7] = True                   # 4 pixels
    before[0, 0] = after[9, 11] = True       # outside the region: ignored
    cp = cleaning_performance(before, after, region)
    assert (cp.c0, cp.c1, cp.ih, cp.iw) == (11, 4, 5, 8)
    assert cp.c_p == pytest.approx(7 / 40)
    assert cp.as_dict() == {'C_p': cp.c_p, 'C0': 11, 'C1': 4, 'Ih': 5, 'Iw': 8}
    whole = cleaning_performance(before, after)
    assert (whole.c0, whole.c1, whole.ih, whole.iw) == (13, 5, 10, 12)
    assert cleaning_performance(after, before, region).c_p == pytest.approx(-7 / 40)


def test_cp_rejects_bad_input():
    a = np.zeros((4, 4), bool)
    with pytest.raises(ValueError, match='one shape'):
        cleaning_performance(a, np.zeros((4, 5), bool))
    with pytest.raises(ValueError, match='region is empty'):
        cleaning_performance(a, a, a)


def test_stain_image_and_area_from_triangles():
    mesh = make_bowl(spacing=0.01)
    passes = np.zeros(mesh.n_faces, np.int8)
    passes[[3, 5, 8]] = [1, 3, 2]
    ids = np.array([[-1, 3, 4], [5, 8, 0]])
    np.testing.assert_array_equal(stain_image_from_triangles(ids, passes),
                                  [[False, True, False], [True, True, False]])
    assert stained_area(mesh, passes) == pytest.approx(mesh.face_areas[[3, 5, 8]].sum())
    assert stained_area(mesh, passes, min_passes=2) == pytest.approx(
        mesh.face_areas[[5, 8]].sum())
    with pytest.raises(ValueError, match='out of range'):
        stain_image_from_triangles(np.array([[mesh.n_faces]]), passes)
    with pytest.raises(ValueError, match='passes: expected'):
        stained_area(mesh, passes[:-1])


def test_cp_from_segmented_frames_matches_the_true_stain_removed():
    camera = camera_from_config()
    mesh = make_bowl()
    model = part_model(mesh)
    T = facing_pose(camera, (0.02, 0.01, 0.46), 25.0, 2.0, 1.0)
    before_passes = blob_stain(mesh, 12)
    after_passes = np.maximum(before_passes.astype(int) - 1, 0)   # one pass over everything
    frames = [render_scene(mesh, T, p, camera, seed=k)
              for k, p in enumerate((before_passes, after_passes))]
    T_cam = invert(camera.T_world_camera) @ T
    views = [view_part(model.projector, T_cam, camera, f.depth) for f in frames]
    region = views[0].visible & views[1].visible
    segs = [segment_stain(f.rgb, region, normals=views[0].normals) for f in frames]
    cp = cleaning_performance(segs[0].labels > 0, segs[1].labels > 0, region)
    truth = cleaning_performance(frames[0].pixel_passes > 0, frames[1].pixel_passes > 0, region)
    assert truth.c_p > 0.01
    assert abs(cp.c_p - truth.c_p) <= 0.05 * truth.c_p
    # the stained area removed (m^2, from triangles seen in both frames) against the truth
    est = [stain_from_frame(model.projector, T_cam, camera, f.rgb, f.depth).estimate
           for f in frames]
    seen = est[0].observed & est[1].observed
    removed = (stained_area(mesh, np.where(seen, est[0].passes, 0))
               - stained_area(mesh, np.where(seen, est[1].passes, 0)))
    true_removed = (stained_area(mesh, np.where(seen, before_passes, 0))
                    - stained_area(mesh, np.where(seen, after_passes, 0)))
    assert true_removed > 1e-3
    assert abs(removed - true_removed) <= 0.05 * true_removed
