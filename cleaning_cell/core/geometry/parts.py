"""Part meshes (§III): build or load a part's mesh, validate, subdivide, stain; write it out.

A prepared part folder holds ``mesh.ply`` (triangle index = patch id), ``stain.npy`` ((F,) int8
passes, the ground truth) and ``part.json``; every node loads the same files with
:func:`load_prepared` (or only the mesh, :func:`load_prepared_mesh`). The command line over this
module is ``cleaning_cell/tools/prepare_part.py``.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cleaning_cell.core.geometry.mesh import (
    MeshError,
    PartMesh,
    check_orientation,
    estimate_subdivided_faces,
    load_mesh,
    save_mesh,
    subdivide_to_area,
    validate_mesh,
)
from cleaning_cell.core.geometry.stain import generate_stain, stain_stats
from cleaning_cell.core.geometry.surfaces import make_surface

FORMAT = 'cleaning_cell.part/1'
MESH_FILE, STAIN_FILE, INFO_FILE = 'mesh.ply', 'stain.npy', 'part.json'
DEFAULT_STAIN_FRACTION = 0.064   # of the faces, --mesh without --stain-faces (demo: 1000/15.6k)
MAX_FACES = 2_000_000            # default bound on a prepared mesh (demo: 33k; 2M: ~10 s, ~1 GB)
PROGRESS_FACES = 200_000         # subdivisions expected to make more show their rounds

Progress = Callable[[str], None]


@dataclass(frozen=True, eq=False)
class PreparedPart:
    """A prepared part: mesh, ground-truth stain (F,) int8 passes, the part.json dict, folder."""

    mesh: PartMesh
    stain: np.ndarray
    info: dict = field(default_factory=dict)
    folder: Path | None = None


class PartSpecError(ValueError):
    """A part's description (generator, params) that cannot be built; the config layer names
    the parts.yaml entry."""


#: stain field -> (default, lo, hi) of a part's stain (explicit values and parts.yaml's)
STAIN_FIELDS: dict[str, tuple[int, int, int]] = {
    'n_faces': (-1, 0, 2 ** 31), 'seed': (0, 0, 2 ** 63 - 1), 'n_blobs': (3, 1, 1000),
    'max_passes': (3, 1, 127)}


def stain_spec(stain_faces: int | None = None, seed: int | None = None,
               n_blobs: int | None = None, max_passes: int | None = None,
               base: dict | None = None) -> dict:
    """Stain settings: explicit values (checked against :data:`STAIN_FIELDS`) win over
    ``base`` (a part's own stain, already checked), then the defaults (``n_faces`` -1: a
    fraction of the faces, :data:`DEFAULT_STAIN_FRACTION`). ``base``'s placed spot
    ``centres`` ((K, 3) m, see :func:`generate_stain_blobs`) are kept unless ``n_blobs`` is
    given."""
    base = base or {}
    out = {}
    for key, value in zip(STAIN_FIELDS, (stain_faces, seed, n_blobs, max_passes), strict=True):
        default, lo, hi = STAIN_FIELDS[key]
        if value is not None:
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise ValueError(f'{key} must be an integer in [{lo}, {hi}], got {value!r}')
            out[key] = value
        else:
            out[key] = base.get(key, default)
    out['centres'] = base.get('centres') if n_blobs is None else None
    return out


def build_generated_part(part: str, generator: str, params: dict, area: float,
                         own_area: float, st: dict, max_faces: int = MAX_FACES,
                         progress: Progress | None = None, source: str = '',
                         config: str = '') -> PreparedPart:
    """A part of a core.geometry.surfaces ``generator`` with ``params`` at faces of at most
    ``area`` m^2 (``own_area``: the part's own face size, which bounds the face count a finer
    ``area`` makes: over ``max_faces`` is refused before the work), stained by ``st``
    (:func:`stain_spec`). ``source`` names the part in errors, ``config`` its file in
    part.json.

    Raises:
        PartSpecError: the generator refuses ``params`` (the message starts with ``source``).
        ValueError: more than ``max_faces`` faces; MeshError: a bad generated mesh.
    """
    if area < own_area:        # the face budget, from the part at its own face size
        coarse = _generate(generator, params, own_area, part, source)
        _check_face_budget(coarse, area, max_faces, f'{source} (generated {generator})')
        if progress is not None and estimate_subdivided_faces(coarse, area) > PROGRESS_FACES:
            progress(f'building {part}: about {estimate_subdivided_faces(coarse, area):,} '
                     'faces')
    mesh = _generate(generator, params, area, part, source)
    mesh, _ = check_part_mesh(mesh, f'{source} (generated {generator})')
    return _finish(mesh, st, area, {'kind': 'generator', 'generator': generator,
                                    'params': params, 'config': config})


def _generate(generator: str, params: dict, area: float, part: str, source: str) -> PartMesh:
    try:
        return make_surface(generator, **params, max_face_area=area, name=part)
    except (TypeError, ValueError) as exc:
        raise PartSpecError(f'{source}: {exc}') from None


def check_part_mesh(mesh: PartMesh, source: str, fix_orientation: bool = False
                    ) -> tuple[PartMesh, list[str]]:
    """The one validation of a part mesh, wherever it comes from (a file, a prepared folder, a
    generator): :func:`~cleaning_cell.core.geometry.mesh.validate_mesh` (not empty, finite
    vertices, plausible size in metres, no degenerate or non-manifold faces, consistent
    winding), then closed surfaces wound inwards
    (:func:`~cleaning_cell.core.geometry.mesh.check_orientation`): flipped with a warning when
    ``fix_orientation`` (prepare_part converting a user's file), else refused.

    Returns:
        (the mesh, possibly flipped; warnings, each naming ``source``).

    Raises:
        MeshError: the message starts with ``source`` and says what to do.
    """
    validate_mesh(mesh, source)
    return check_orientation(mesh, source, fix=fix_orientation)


def load_part_mesh(path: str | os.PathLike, name: str | None = None) -> PartMesh:
    """A part mesh file (metres) loaded and checked by :func:`check_part_mesh` (a mesh wound
    inwards is refused: ``prepare_part --mesh`` flips it)."""
    mesh = load_mesh(Path(path), validate=False, name=name)
    return check_part_mesh(mesh, str(path))[0]


def load_prepared_mesh(folder: str | os.PathLike) -> PartMesh:
    """The mesh.ply of a prepared part folder, checked by :func:`check_part_mesh` and against
    its part.json (face count)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MeshError(f'{folder}: not a prepared part folder (' + (
            'it is a file' if folder.exists() else 'no such folder') + ')')
    info = read_part_info(folder)
    mesh = load_part_mesh(folder / MESH_FILE, name=info.get('name', folder.name))
    if info.get('n_faces') not in (None, mesh.n_faces):
        raise MeshError(f'{folder / INFO_FILE}: n_faces {info["n_faces"]} but the mesh has '
                        f'{mesh.n_faces}')
    return mesh


def prepare_part(part: str | None = None, out: str | os.PathLike = 'out/parts', *,
                 mesh_path: str | os.PathLike | None = None, name: str | None = None,
                 max_face_area: float | None = None, stain_faces: int | None = None,
                 seed: int | None = None, n_blobs: int | None = None,
                 max_passes: int | None = None, scale: float = 1.0,
                 builder: Callable[..., PreparedPart] | None = None, tip_area: float,
                 force: bool = False,
                 max_faces: int = MAX_FACES, progress: Progress | None = None,
                 check: Callable[[PreparedPart], None] | None = None) -> PreparedPart:
    """Prepare a part and write ``<out>/<name>/{mesh.ply, stain.npy, part.json}``.

    Either ``part`` (a name ``builder`` builds: the config layer's ``build_part`` of
    parts.yaml, called with the overrides as keywords)
    or ``mesh_path`` (an STL/OBJ/PLY in metres, or in other units with ``scale`` metres per file
    unit; ``max_face_area`` defaults to ``tip_area``, the tool tip area pi d^2 / 4 of cell.yaml
    (``settings.geometry.tip_area``), ``stain_faces`` to
    6.4 % of the faces, ``seed`` to 0).

    An existing, non-empty ``<out>/<name>`` is refused before any work unless ``force``; a mesh
    that would have more than ``max_faces`` faces is refused before subdividing, with the count
    it would make; ``progress`` gets a line per subdivision round of a long run; ``check``
    (e.g. the cell fit) may refuse the built part by raising, before anything is written.

    Raises:
        MeshError, ValueError: bad input, with a message naming it.
    """
    if (part is None) == (mesh_path is None):
        raise ValueError('give exactly one of a part name or a mesh file')
    if isinstance(max_faces, bool) or not isinstance(max_faces, int) or max_faces < 1:
        raise ValueError(f'max_faces must be a positive integer, got {max_faces!r}')
    label = name or (part if part is not None else Path(mesh_path).stem)
    target = Path(out) / label
    if not force and (target.is_file() or (target.is_dir() and any(target.iterdir()))):
        raise ValueError(f'{target}: already exists (a part prepared before?); use --force to '
                         'overwrite it, or another --out / --name')
    if part is not None:
        if builder is None:
            raise ValueError('a part name needs the parts config')
        prepared = builder(part, max_face_area=max_face_area, stain_faces=stain_faces,
                           seed=seed, n_blobs=n_blobs, max_passes=max_passes,
                           max_faces=max_faces, progress=progress)
    else:
        prepared = _prepare_file(Path(mesh_path), label, tip_area, max_face_area, stain_faces,
                                 seed, n_blobs, max_passes, scale, max_faces, progress)
    if check is not None:
        check(prepared)
    return write_prepared(prepared, target, label)


def write_prepared(prepared: PreparedPart, folder: str | os.PathLike,
                   name: str | None = None) -> PreparedPart:
    """Write mesh.ply, stain.npy and part.json into ``folder``; checks the PLY round trip."""
    folder = Path(folder)
    mesh = prepared.mesh if name is None else PartMesh(prepared.mesh.vertices,
                                                       prepared.mesh.faces, name)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f'{folder}: cannot create output folder: {exc.strerror}') from None
    save_mesh(mesh, folder / MESH_FILE)
    back = load_mesh(folder / MESH_FILE, validate=False)
    if not (np.array_equal(back.vertices, mesh.vertices)
            and np.array_equal(back.faces, mesh.faces)):
        raise MeshError(f'{folder / MESH_FILE}: written mesh does not read back identically')
    np.save(folder / STAIN_FILE, np.asarray(prepared.stain, dtype=np.int8))
    info = dict(prepared.info, name=mesh.name,
                mesh_sha256=hashlib.sha256((folder / MESH_FILE).read_bytes()).hexdigest())
    (folder / INFO_FILE).write_text(json.dumps(info, indent=2) + '\n')
    return PreparedPart(mesh, prepared.stain, info, folder)


def load_prepared(folder: str | os.PathLike) -> tuple[PartMesh, np.ndarray]:
    """Load a prepared part folder: (mesh with the saved vertex/face order, (F,) int8 stain).

    The mesh is checked by :func:`check_part_mesh` (as prepare_part checks a mesh file).

    Raises:
        MeshError: a missing/unreadable file, a bad mesh (NaN vertex, in millimetres, wound
            inwards, ...) or a stain that does not match the mesh; the message names the file.
    """
    folder = Path(folder)
    mesh = load_prepared_mesh(folder)
    path = folder / STAIN_FILE
    try:
        stain = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MeshError(f'{path}: stain file not found') from None
    except (OSError, ValueError) as exc:
        raise MeshError(f'{path}: cannot read stain: {exc}') from None
    if stain.shape != (mesh.n_faces,) or stain.dtype != np.int8:
        raise MeshError(f'{path}: stain has shape {stain.shape} dtype {stain.dtype}, expected '
                        f'({mesh.n_faces},) int8 for {folder / MESH_FILE}')
    if stain.size and stain.min() < 0:
        raise MeshError(f'{path}: stain passes must be >= 0, got {int(stain.min())}')
    return mesh, stain


def load_prepared_part(folder: str | os.PathLike) -> PreparedPart:
    """:func:`load_prepared` as a PreparedPart (mesh, stain, part.json, folder)."""
    mesh, stain = load_prepared(folder)
    return PreparedPart(mesh, stain, read_part_info(folder), Path(folder))


def read_part_info(folder: str | os.PathLike) -> dict:
    """The part.json of a prepared folder as a dict."""
    path = Path(folder) / INFO_FILE
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise MeshError(f'{path}: not a prepared part folder (part.json not found)') from None
    except (OSError, json.JSONDecodeError) as exc:
        raise MeshError(f'{path}: cannot read part info: {exc}') from None
    if not isinstance(info, dict):
        raise MeshError(f'{path}: part info must be a JSON object')
    return info


# --------------------------------------------------------------------------- helpers

def positive(field_name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0:
        raise ValueError(f'{field_name} must be a positive number, got {value!r}')
    return float(value)


def _check_face_budget(mesh: PartMesh, area: float, max_faces: int, src: str) -> int:
    """Refuse (ValueError) a subdivision expected to make more than ``max_faces`` faces, naming
    the count and the smallest face area that fits; returns the expected count."""
    expected = estimate_subdivided_faces(mesh, area)
    if expected <= max_faces:
        return expected
    lo, hi = area, max(area, float(mesh.face_areas.max()))   # the area that fits, by bisection
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if estimate_subdivided_faces(mesh, mid) > max_faces else (lo, mid)
    raise ValueError(f'{src}: subdividing its {mesh.n_faces} faces ({mesh.total_area * 1e4:.1f} '
                     f'cm^2) to at most {area:.3g} m^2 each would make about {expected:,} faces, '
                     f'over the limit of {max_faces:,}: use --max-face-area {hi:.2g} or more, '
                     'or raise --max-faces')


def prepare_mesh(raw: PartMesh, src: str, area: float, scale: float, st: dict,
                  max_faces: int, progress: Progress | None, source: dict) -> PreparedPart:
    """Scale, check (flipping a surface wound inwards, with a warning), bound, subdivide,
    check again, stain."""
    raw = PartMesh(raw.vertices * scale, raw.faces, raw.name)
    raw, warnings = check_part_mesh(raw, src, fix_orientation=True)
    for w in warnings:
        if progress is not None:
            progress(f'warning: {w}')
    expected = _check_face_budget(raw, area, max_faces, src)
    report = None
    if progress is not None and expected > PROGRESS_FACES:
        progress(f'subdividing {src}: {raw.n_faces:,} faces to about {expected:,}')

        def report(k: int, n: int) -> None:
            progress(f'subdividing {src}: round {k}, {n:,} faces')
    mesh = subdivide_to_area(raw, area, progress=report)
    mesh, _ = check_part_mesh(mesh, f'{src} (subdivided)')
    if st['n_faces'] == -1:
        st['n_faces'] = round(DEFAULT_STAIN_FRACTION * mesh.n_faces)
    prepared = _finish(mesh, st, area, dict(source, scale=scale, n_faces_in_file=raw.n_faces))
    if warnings:
        prepared.info['warnings'] = warnings
    return prepared


def _prepare_file(path: Path, name: str | None, tip_area: float, max_face_area: float | None,
                  stain_faces: int | None, seed: int | None, n_blobs: int | None,
                  max_passes: int | None, scale: float, max_faces: int = MAX_FACES,
                  progress: Progress | None = None) -> PreparedPart:
    scale = positive('scale', scale)
    area = positive('max_face_area', tip_area if max_face_area is None else max_face_area)
    st = stain_spec(stain_faces, seed, n_blobs, max_passes)
    raw = load_mesh(path, validate=False, name=name or path.stem)
    return prepare_mesh(raw, str(path), area, scale, st, max_faces, progress,
                         {'kind': 'file', 'path': str(path.resolve())})


def _finish(mesh: PartMesh, st: dict, max_face_area: float, source: dict) -> PreparedPart:
    if st['n_faces'] > mesh.n_faces:
        raise ValueError(f'{mesh.name}: stain of {st["n_faces"]} faces does not fit a mesh of '
                         f'{mesh.n_faces} faces')
    stain = generate_stain(mesh, st['n_faces'], st['seed'], st['n_blobs'], st['max_passes'],
                           st['centres'])
    stats = stain_stats(mesh, stain)
    a = mesh.face_areas
    info = {
        'format': FORMAT,
        'name': mesh.name,
        'source': source,
        'n_vertices': mesh.n_vertices,
        'n_faces': mesh.n_faces,
        'total_area': mesh.total_area,
        'face_area': {'min': float(a.min()), 'mean': float(a.mean()), 'max': float(a.max())},
        'max_face_area': max_face_area,
        'bounds': mesh.bounds.tolist(),
        'stain': dict(stats, faces_per_pass={str(k): v for k, v in
                                             stats['faces_per_pass'].items()},
                      seed=st['seed'], n_blobs=st['n_blobs'], max_passes=st['max_passes'],
                      **({} if st['centres'] is None else
                         {'centres': np.asarray(st['centres']).tolist()})),
        'files': {'mesh': MESH_FILE, 'stain': STAIN_FILE},
    }
    return PreparedPart(mesh, stain, info, None)
