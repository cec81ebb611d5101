# Parts: the synthetic test surfaces of the paper (§IX-A) and the demo bowl (§IX-B).
# Units: metres, m^2, degrees where a name ends in _deg. Each part is built by
# cleaning_cell.core.surfaces.make_surface(generator, **params), subdivided until every face is at
# most max_face_area (the tool tip area bound a_m of §III), and stained by
# cleaning_cell.core.stain.generate_stain(mesh, n_faces, seed, n_blobs, max_passes).
# `python -m cleaning_cell.tools.prepare_part --part NAME` writes the prepared mesh + stain.

demo_part: demo_bowl                 # the built-in part of the main job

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

  demo_bowl:                         # ~15.7k faces, 1472.8 cm^2, faces < 10 mm^2; no symmetry
    generator: demo_bowl
    params:
      semi_axes: [0.2021, 0.1555]    # X = x / a, Y = y / b
      depth: 0.1394                  # z = depth (X^2 + Y^2) (1 + skew X)
      skew: 0.15
      tilt_deg: 5.0                  # rim plane z = depth + tan(tilt) (x cos(az) + y sin(az))
      tilt_azimuth_deg: 30.0
      mean_face_area: 9.45e-6
    max_face_area: 1.0e-5            # 10 mm^2
    stain: {n_faces: 1000, n_blobs: 3, max_passes: 3, seed: 1}
