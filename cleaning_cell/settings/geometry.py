"""The config layer of core/geometry: parts.yaml (a part's generator and params or mesh file,
scale, face size, stain, views) and cell.yaml's tool tip area -> core's part builders; the
stain of a part entry."""
from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import numpy as np

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.geometry import parts as core_parts
from cleaning_cell.core.geometry.mesh import MeshError, PartMesh, load_mesh
from cleaning_cell.core.geometry.parts import (
    MAX_FACES,
    STAIN_FIELDS,
    PartSpecError,
    PreparedPart,
    Progress,
    load_part_mesh,
    load_prepared_mesh,
    positive,
    prepare_mesh,
    stain_spec,
)
from cleaning_cell.core.geometry.stain import generate_stain
from cleaning_cell.core.geometry.surfaces import SURFACES


def part_names(cfg: Config) -> list[str]:
    """Names of the parts in the parts config ``cfg`` (``parts:`` keys)."""
    return sorted(cfg.section('parts').data)


def demo_part_name(cfg: Config) -> str:
    """The ``demo_part`` entry of the parts config ``cfg`` (the main job's built-in part)."""
    return cfg.get_str('demo_part', choices=sorted(cfg.section('parts').data))


def tip_area(cell: Config) -> float:
    """m^2, the tool tip area pi d^2 / 4 of cell.yaml (the default face size bound)."""
    d = cell.get_float('tool.tip_diameter', lo=1e-4, hi=1.0)
    return math.pi * d * d / 4.0


def build_part(part: str, cfg: Config, *, tip_area: float,
               max_face_area: float | None = None, stain_faces: int | None = None,
               seed: int | None = None, n_blobs: int | None = None,
               max_passes: int | None = None, max_faces: int = MAX_FACES,
               progress: Progress | None = None) -> PreparedPart:
    """Build part ``part`` of the parts config ``cfg`` (parts.yaml) in memory; keyword
    arguments override it. ``tip_area`` (m^2, :func:`tip_area` of cell.yaml) bounds the faces
    of a ``mesh:`` entry without its own ``max_face_area``.

    A part is either ``generator:`` (+ ``params``) of core.geometry.surfaces, or ``mesh:`` a file
    (STL/OBJ/PLY; a relative path is taken from the parts YAML's folder) with ``scale`` (metres
    per file unit, default 1) and optional ``max_face_area`` (default the tool tip area); both
    take ``stain: {n_faces, seed, n_blobs, max_passes}``. A mesh file goes through the same
    checks as ``prepare_part --mesh`` (core.geometry.parts.check_part_mesh).

    Raises:
        ConfigError: unknown part or a bad field (the message names file, field, value).
        MeshError: the mesh file is unusable (the message names it).
        ValueError: a bad override, more than ``max_faces`` faces, or a stain that does not
            fit the mesh.
    """
    parts = cfg.section('parts')
    if part not in parts.data:
        known = ', '.join(sorted(parts.data))
        raise ConfigError(f'{cfg.source}: no part {part!r} (parts: {known})')
    spec = parts.section(part)
    if spec.has('mesh') and spec.has('generator'):
        raise ConfigError(f'{spec.source}: give either \'generator\' or \'mesh\', not both')
    overrides = (stain_faces, seed, n_blobs, max_passes)
    if spec.has('mesh'):
        return _with_views(spec, _build_mesh_entry(
            part, spec, Path(cfg.source).parent, tip_area, max_face_area, overrides,
            max_faces, progress))
    if not spec.has('generator'):
        raise ConfigError(f'{spec.source}: field \'generator\': missing (or give \'mesh\': '
                          'a mesh file, with \'scale\')')
    generator = spec.get_str('generator', choices=list(SURFACES))
    params = spec.get('params', {}) or {}
    if not isinstance(params, dict):
        raise ConfigError(f'{spec.source}: field \'params\': must be a mapping, got {params!r}')
    area = positive('max_face_area', max_face_area) if max_face_area is not None \
        else spec.get_float('max_face_area', lo=1e-12, hi=1.0)
    st = _stain_spec(spec, overrides)
    own_area = spec.get_float('max_face_area', lo=1e-12, hi=1.0)
    try:
        prepared = core_parts.build_generated_part(part, generator, params, area, own_area, st,
                                                   max_faces, progress, spec.source, cfg.source)
    except PartSpecError as exc:
        raise ConfigError(str(exc)) from None
    return _with_views(spec, prepared)


def _with_views(spec: Config, prepared: PreparedPart) -> PreparedPart:
    """Record the entry's ``observation_views`` (default 1) in part.json: the job shows a
    prepared folder to the camera in as many views as its parts.yaml entry."""
    prepared.info['observation_views'] = spec.get_int('observation_views', 1, lo=1, hi=100)
    return prepared


def _stain_spec(spec: Config, overrides: tuple[int | None, ...]) -> dict:
    """Stain settings: explicit values win over the entry's ``stain`` section (where it is,
    its n_faces and seed are required)."""
    base = {}
    if spec.has('stain'):
        st = spec.section('stain')
        for (key, (_, lo, hi)), value in zip(STAIN_FIELDS.items(), overrides, strict=True):
            if value is None and (key in ('n_faces', 'seed') or st.has(key)):
                base[key] = st.get_int(key, lo=lo, hi=hi)
        base['centres'] = stain_centres(st)
    return stain_spec(*overrides, base=base)


def _build_mesh_entry(part: str, spec: Config, base: Path, tip_area: float,
                      max_face_area: float | None, overrides: tuple[int | None, ...],
                      max_faces: int, progress: Progress | None) -> PreparedPart:
    """A parts.yaml ``mesh:`` entry: the file (relative to the YAML's folder), ``scale``,
    ``max_face_area`` (default the tool tip area) and ``stain``, prepared as
    ``prepare_part --mesh`` prepares a file."""
    rel = spec.get_str('mesh')
    if not rel:
        raise ConfigError(f'{spec.source}: field \'mesh\': empty path')
    path = Path(rel).expanduser()
    path = path if path.is_absolute() else base / path
    scale = spec.get_float('scale', 1.0, lo=1e-9, hi=1e3)
    if max_face_area is not None:
        area = positive('max_face_area', max_face_area)
    elif spec.has('max_face_area'):
        area = spec.get_float('max_face_area', lo=1e-12, hi=1.0)
    else:
        area = tip_area
    if spec.has('params'):
        raise ConfigError(f'{spec.source}: field \'params\': only for a \'generator\' part')
    st = _stain_spec(spec, overrides)
    try:
        raw = load_mesh(path, validate=False, name=part)
    except MeshError as exc:
        raise MeshError(f'{spec.source}: field \'mesh\': {exc}') from None
    return prepare_mesh(raw, str(path), area, scale, st, max_faces, progress,
                        {'kind': 'file', 'path': str(path.resolve()), 'config': spec.source})


def prepare_part(part: str | None = None, out='out/parts', *, parts: Config | None = None,
                 tip_area: float, **kwargs) -> PreparedPart:
    """core.geometry.parts.prepare_part with a part name built from the parts config
    ``parts`` (:func:`build_part`)."""
    builder = partial(build_part, cfg=parts, tip_area=tip_area) if parts is not None else None
    return core_parts.prepare_part(part, out, builder=builder, tip_area=tip_area, **kwargs)


def node_part_mesh(part_folder: str = '', mesh_file: str = '', part: str = '', *,
                   parts: Config, tip_area: float) -> PartMesh:
    """The part mesh a node works on, by its parameters, first that is set: a prepared folder's
    mesh.ply, a mesh file, or the part of the parts config ``parts`` (default its demo part)
    built exactly as :func:`build_part` builds it for the driver (same triangle order; the
    stain is not read; ``tip_area`` as there).

    Every source goes through core.geometry.parts.check_part_mesh (NaN, size, degenerate
    faces, winding, faces wound inwards).

    Raises:
        MeshError, ValueError: the file or part cannot be loaded (the message names it).
    """
    if part_folder:
        return load_prepared_mesh(part_folder)
    if mesh_file:
        return load_part_mesh(mesh_file)
    return build_part(part or demo_part_name(parts), parts, tip_area=tip_area).mesh


def stain_for(part_name: str, mesh: PartMesh, cfg: Config) -> np.ndarray:
    """The stain of ``parts.<part_name>.stain`` in the parts config ``cfg`` (n_faces, seed,
    n_blobs, max_passes).

    Raises:
        cleaning_cell.config.ConfigError: missing part or bad stain fields.
        ValueError: the stain does not fit the mesh (e.g. more faces than it has).
    """
    if not cfg.has(f'parts.{part_name}'):
        names = sorted(cfg.get('parts', {}) or {})
        raise ConfigError(f'{cfg.source}: no part {part_name!r} (parts: {", ".join(names)})')
    st = cfg.section(f'parts.{part_name}.stain')
    return generate_stain(mesh, st.get_int('n_faces', lo=0), st.get_int('seed', lo=0),
                          st.get_int('n_blobs', 3, lo=1), st.get_int('max_passes', 3, lo=1,
                                                                   hi=127),
                          stain_centres(st))


def stain_centres(st: Config) -> np.ndarray | None:
    """The optional ``centres`` of a stain section: (K, 3) part-frame points (m) of placed
    spots, or None."""
    if not st.has('centres'):
        return None
    raw = st.get('centres')
    try:
        c = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        c = np.zeros((0, 0))
    if c.ndim != 2 or c.shape[1:] != (3,) or not np.isfinite(c).all():
        raise ConfigError(f'{st.source}: field \'centres\': must be a list of [x, y, z] points '
                          f'in metres, got {raw!r}')
    return c

