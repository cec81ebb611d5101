# Parts: the synthetic test surfaces of the paper (§IX-A), the demo bowl (§IX-B) and more
# cell-sized parts.
# Units: metres, m^2, degrees where a name ends in _deg. Each part is built by
# cleaning_cell.core.geometry.surfaces.make_surface(generator, **params), subdivided until every face is at
# most max_face_area (the tool tip area bound a_m of §III), and stained by
# cleaning_cell.core.geometry.stain.generate_stain(mesh, n_faces, seed, n_blobs, max_passes).
# `python -m cleaning_cell.tools.prepare_part --part NAME` writes the prepared mesh + stain.
# A part from a mesh file instead of a generator (STL/OBJ/PLY; a relative path is taken from
# this file's folder), checked as `prepare_part --mesh` checks a file (NaN, size in metres,
# winding, faces wound inwards), subdivided to max_face_area (default the tool tip area):
#   my_part:
#     mesh: meshes/my_part.stl
#     scale: 0.001                     # metres per file unit (a file in millimetres)
#     max_face_area: 1.0e-5
#     stain: {n_faces: 500, n_blobs: 3, max_passes: 3, seed: 1}
#     observation_views: 1

demo_part: demo_bowl_rim             # the built-in part of the main job (3 setups)

parts:
  sine:                              # 1600 x 1600 x 500 mm
    generator: sine
    params: {size: 1.6, height: 0.5, period: 0.8}
    max_face_area: 1.5e-4            # 1.5 cm^2
    stain: {n_faces: 4800, n_blobs: 3, max_passes: 3, seed: 11}

  schwefel:                          # 600 x 600 x 350 mm
    generator: schwefel
    params: {size: 0.6, height: 0.35}
    max_face_area: 1.5e-4
    stain: {n_faces: 4200, n_blobs: 3, max_passes: 3, seed: 12}

  concave_bowl:                      # 1200 x 1200 x 530 mm, cleaned inside
    generator: concave_bowl
    params: {diameter: 1.2, depth: 0.53}
    max_face_area: 1.5e-4
    stain: {n_faces: 4500, n_blobs: 3, max_passes: 3, seed: 13}

  hyperboloid:                       # 1200 x 1200 x 412 mm, cleaned outside
    generator: hyperboloid
    params: {diameter: 1.2, height: 0.412, waist_diameter: 0.84}
    max_face_area: 1.5e-4
    stain: {n_faces: 4400, n_blobs: 3, max_passes: 3, seed: 14}

  demo_bowl:                         # the 4 mm-wall shell, 20 spots inside and out: 2 setups
    # The shell of demo_bowl_splatter (inside = demo_bowl_single's mesh, faces 0..15727) with a
    # stain of 20 spots of ~50 triangles (1000 in all, 1..3 passes), inside and outside: the
    # holder shows the part to the camera in 4 views (cell.yaml observation.views) and the
    # planner needs 2 setups (the outside and the inside are not reached from one part pose).
    # Larger spots, seeds 0..5 and 12/20/40 spots all plan to 2 setups; only a fine splatter
    # (demo_bowl_splatter) needs 3.
    generator: demo_bowl_shell
    # 4 views (3 before: 98.5 % removed, now 99.4 %: the 4th sees the inner wall's far side)
    observation_views: 4
    params:
      thickness: 0.004
      semi_axes: [0.2021, 0.1555]
      depth: 0.1394
      skew: 0.15
      tilt_deg: 5.0
      tilt_azimuth_deg: 30.0
      mean_face_area: 9.45e-6
    max_face_area: 1.0e-5
    stain: {n_faces: 1000, n_blobs: 20, max_passes: 3, seed: 0}

  demo_bowl_rim:                     # the main job's demo: 20 placed spots along the rim, 3 setups
    # The demo_bowl shell with a stain of 20 spots of 50 triangles placed (stain.centres) where
    # no two part poses reach them all: 14 on the outer wall (13 high, under the rim) and 6 on
    # the inner wall just under the rim, all round the bowl. Chosen greedily over the fine-uniform setup grid of planner.yaml's
    # space (every pose's reach tested on the spots' triangles): the planner plans 3 setups
    # (proved optimal over its candidates); the holder presents the part in all three. Near the
    # rim the wall's two sides lie within one tool footprint: raster islands and normals keep
    # each side apart (core/geometry/mesh.py corner_normals, core/paths/raster.py).
    generator: demo_bowl_shell
    # 4 views: perception observes 910 of the 1000 stained triangles in the first 3, 971 in 4
    # (the inner wall under the rim on the far side is seen only from the 4th); with 3 views the
    # job ended at 98.8 %, the triangles never seen left.
    observation_views: 4
    params:
      thickness: 0.004
      semi_axes: [0.2021, 0.1555]
      depth: 0.1394
      skew: 0.15
      tilt_deg: 5.0
      tilt_azimuth_deg: 30.0
      mean_face_area: 9.45e-6
    max_face_area: 1.0e-5
    stain:
      n_faces: 1000
      n_blobs: 20
      max_passes: 3
      seed: 0
      centres:                       # m, part frame (the face nearest each point)
        - [-0.193, -0.045, 0.119]
        - [-0.162, -0.073, 0.100]
        - [-0.073, -0.126, 0.097]
        - [-0.050, -0.147, 0.120]
        - [0.013, -0.145, 0.115]
        - [0.065, -0.129, 0.107]
        - [0.100, -0.123, 0.130]
        - [0.172, -0.078, 0.146]
        - [0.166, -0.051, 0.116]
        - [0.191, -0.034, 0.150]
        - [0.200, 0.003, 0.154]
        - [0.178, 0.071, 0.147]
        - [0.135, 0.113, 0.150]
        - [0.040, 0.143, 0.120]
        - [-0.038, 0.142, 0.110]
        - [-0.112, 0.138, 0.136]
        - [-0.126, 0.114, 0.110]
        - [-0.176, 0.084, 0.120]
        - [-0.141, 0.024, 0.059]
        - [-0.209, 0.005, 0.120]

  demo_bowl_splatter:                # the shell with a 300-spot splatter: 3 setups (slow to run)
    # A closed shell: the inside is exactly demo_bowl_single's mesh (faces 0..15727, same
    # indices), then the outside and the rim band (cleaning_cell.core.geometry.surfaces.demo_bowl_shell).
    # Why a shell: on the one-sheet bowl every inner triangle is reached from a single setup
    # (hundreds of setups of the planner.yaml space reach all of them), so no stain on it needs
    # more than one. The stain is a splatter of 300 spots (about 3 triangles each, 1..3
    # passes) spread over the whole shell, inside and out (the generator keeps spot centres
    # apart); spots under the outer rim all around the bowl cannot be cleaned from fewer than
    # three part poses (the cleaner reaches about half the outer wall per pose). The planner
    # with planner.yaml defaults plans 3 setups, 0 unreachable, for each of seeds 0..3 here;
    # larger spots (n_blobs 3..200) need only 1 or 2. test/test_demo_parts.py checks it.
    # 454 of the 1000 triangles are inside. Its spots (~3 triangles, ~3 px in the camera)
    # are at the limit of what perception resolves (about 2 in 3 are found), and its passes
    # are ~120 short segments each: the main job uses the 20-spot demo_bowl instead.
    generator: demo_bowl_shell
    observation_views: 3             # cell.yaml observation.views: the inside, then the outside
    params:
      thickness: 0.004               # m, the wall
      semi_axes: [0.2021, 0.1555]    # the rest as demo_bowl_single
      depth: 0.1394
      skew: 0.15
      tilt_deg: 5.0
      tilt_azimuth_deg: 30.0
      mean_face_area: 9.45e-6
    max_face_area: 1.0e-5            # 10 mm^2
    stain: {n_faces: 1000, n_blobs: 300, max_passes: 3, seed: 3}

  demo_bowl_single:                  # ~15.7k faces, 1472.8 cm^2, faces < 10 mm^2; no symmetry
    generator: demo_bowl             # one sheet; its stain needs ONE setup
    params:
      semi_axes: [0.2021, 0.1555]    # X = x / a, Y = y / b
      depth: 0.1394                  # z = depth (X^2 + Y^2) (1 + skew X)
      skew: 0.15
      tilt_deg: 5.0                  # rim plane z = depth + tan(tilt) (x cos(az) + y sin(az))
      tilt_azimuth_deg: 30.0
      mean_face_area: 9.45e-6
    max_face_area: 1.0e-5            # 10 mm^2
    stain: {n_faces: 1000, n_blobs: 3, max_passes: 3, seed: 1}

  saddle_panel:                      # 360 x 270 mm shallow saddle, ~12.4k faces, cleaned on top
    generator: saddle_panel
    params: {size: [0.36, 0.27], rise: 0.03, sag: 0.025, skew: 0.2}
    max_face_area: 1.0e-5
    stain: {n_faces: 600, n_blobs: 2, max_passes: 3, seed: 21}

  elliptic_dome:                     # 360 x 280 x 90 mm dome cover, ~10.9k faces, cleaned outside
    generator: elliptic_dome
    params: {semi_axes: [0.18, 0.14], height: 0.09, skew: 0.15}
    max_face_area: 1.0e-5
    stain: {n_faces: 800, n_blobs: 3, max_passes: 3, seed: 22}

  test_coupon:                       # parameter learning (§VIII): a 200 x 150 mm shallow saddle
    # One experiment = one straight contact stroke along the coupon's x axis through its centre
    # (cleaning_cell/core/params/experiment.py); the sim re-applies this stain between
    # experiments (sim_driver's sim/repaint). One blob over most of the coupon: 2 paint layers
    # at its core, 1 towards its rim, so a stroke's C_p grades with the removal depth.
    # Two locating bosses (6 mm high, radius 8 mm) off the stroke's strip pin the coupon's pose
    # along y: without them the shallow saddle slides along y under ICP (2.6-16 mm seen), the
    # stroke, placed from the observed pose, misses part of its region and C_p is biased.
    generator: saddle_panel
    params: {size: [0.2, 0.15], rise: 0.015, sag: 0.012, skew: 0.3,
             bosses: [[-0.05, 0.05, 0.006, 0.008], [0.05, -0.05, 0.006, 0.008]]}
    max_face_area: 1.0e-5
    stain: {n_faces: 1400, n_blobs: 1, max_passes: 2, seed: 5}
