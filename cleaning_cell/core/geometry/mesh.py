"""Part meshes: load/save STL/OBJ/PLY with open3d, validate, derived geometry, subdivision.

A part is a triangle mesh in metres; triangle index = patch id everywhere, so PLY round trips keep
the exact vertex and face order.
"""
from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import open3d as o3d
import scipy.sparse
import scipy.sparse.csgraph

MESH_EXTENSIONS = ('.stl', '.obj', '.ply')
MAX_DIAGONAL = 5.0       # m: a bigger bounding-box diagonal means the file is in millimetres
MIN_EXTENT = 0.01        # m: a smaller largest extent means the file is not in metres
CREASE_COS = 0.5        # faces meeting at a sharper angle than 60 deg do not share smooth normals
DEGENERATE_REL_AREA = 1e-12  # a face smaller than this times diagonal^2 has zero area


class MeshError(ValueError):
    """A mesh file or mesh is unusable; the message starts with the file or source name."""


@dataclass(frozen=True, eq=False)
class PartMesh:
    """A triangle mesh in the part frame.

    Attributes:
        vertices: (V, 3) float64, metres, part frame (read-only copy).
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from the cleaned side.
        name: a label used in messages and file names.

    Derived arrays are computed on first use and cached; the arrays are read-only so the cache
    stays valid.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = 'part'

    def __post_init__(self) -> None:
        v = np.array(self.vertices, dtype=np.float64, copy=True)
        f_in = np.asarray(self.faces)
        v = v.reshape(0, 3) if v.size == 0 else v
        f_in = f_in.reshape(0, 3) if f_in.size == 0 else f_in
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f'{self.name}: vertices must have shape (V, 3), got {v.shape}')
        if f_in.ndim != 2 or f_in.shape[1] != 3:
            raise ValueError(f'{self.name}: faces must have shape (F, 3), got {f_in.shape}')
        f = f_in.astype(np.int64)
        if f_in.dtype.kind not in 'iu' and not np.array_equal(f, f_in):
            raise ValueError(f'{self.name}: faces must be integer vertex indices')
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, 'vertices', v)
        object.__setattr__(self, 'faces', f)

    def __repr__(self) -> str:
        return f'PartMesh({self.name!r}, {self.n_vertices} vertices, {self.n_faces} faces)'

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @cached_property
    def _cross(self) -> np.ndarray:
        """(F, 3) (v1 - v0) x (v2 - v0): twice the area times the unit normal."""
        tri = self.vertices[self.faces]
        return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(F,) float64, m^2."""
        return _frozen(0.5 * np.linalg.norm(self._cross, axis=1))

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit normals out of the cleaned side (right-hand rule); zero for degenerate."""
        norm = np.linalg.norm(self._cross, axis=1, keepdims=True)
        return _frozen(np.divide(self._cross, norm, out=np.zeros_like(self._cross),
                                 where=norm > 0))

    @cached_property
    def face_centroids(self) -> np.ndarray:
        """(F, 3) float64, metres."""
        return _frozen(self.vertices[self.faces].mean(axis=1))

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(V, 3) unit, area-weighted mean of the incident face normals (zero if isolated)."""
        acc = np.zeros((self.n_vertices, 3))
        for k in range(3):
            np.add.at(acc, self.faces[:, k], self._cross)
        norm = np.linalg.norm(acc, axis=1, keepdims=True)
        return _frozen(np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0))

    @cached_property
    def corner_normals(self) -> np.ndarray:
        """(F, 3, 3) unit smooth normal of each face corner: the area-weighted mean of the
        normals of the faces round that vertex within 60 deg (``CREASE_COS``) of this face's.
        Equal to :attr:`vertex_normals` on a smooth surface; at a crease (the rim of a thin
        wall) each side keeps its own normal instead of the average across the edge."""
        F = self.n_faces
        if F == 0:
            return _frozen(np.zeros((0, 3, 3)))
        inc = scipy.sparse.csr_matrix(
            (np.ones(3 * F), (self.faces.reshape(-1), np.repeat(np.arange(F), 3))),
            shape=(self.n_vertices, F))
        v = self.faces.reshape(-1)                              # corner c = 3 f + k
        counts = np.diff(inc.indptr)[v]
        corner = np.repeat(np.arange(3 * F), counts)
        start = np.repeat(inc.indptr[v] - np.cumsum(counts) + counts, counts)
        g = inc.indices[np.arange(len(corner)) + start]
        nf = self.face_normals
        keep = np.einsum('ij,ij->i', nf[corner // 3], nf[g]) >= CREASE_COS
        acc = np.zeros((3 * F, 3))
        np.add.at(acc, corner[keep], self._cross[g[keep]])
        norm = np.linalg.norm(acc, axis=1, keepdims=True)
        out = np.divide(acc, norm, out=np.repeat(nf, 3, axis=0), where=norm > 0)
        return _frozen(out.reshape(F, 3, 3))

    @cached_property
    def _edge_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique undirected edges (E, 2) and the edge id of each face side (F, 3).

        Side k of face f runs from ``faces[f, k]`` to ``faces[f, (k + 1) % 3]``.
        """
        sides = np.stack([self.faces, np.roll(self.faces, -1, axis=1)], axis=2)  # (F, 3, 2)
        keys = np.sort(sides.reshape(-1, 2), axis=1)
        if keys.shape[0] == 0:
            return np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64)
        edges, inverse = np.unique(keys, axis=0, return_inverse=True)
        return _frozen(edges.astype(np.int64)), _frozen(inverse.reshape(-1, 3).astype(np.int64))

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique undirected vertex pairs, each sorted (i < j), rows sorted."""
        return self._edge_table[0]

    @property
    def face_edges(self) -> np.ndarray:
        """(F, 3) int64 index into :attr:`edges` of side k = (faces[:, k], faces[:, k+1])."""
        return self._edge_table[1]

    @cached_property
    def edge_face_counts(self) -> np.ndarray:
        """(E,) int64 number of faces using each edge (1 boundary, 2 interior, >2 non-manifold)."""
        return _frozen(np.bincount(self.face_edges.ravel(), minlength=len(self.edges)))

    @cached_property
    def face_adjacency(self) -> np.ndarray:
        """(A, 2) int64 pairs of faces sharing an edge, each pair once with i < j, sorted."""
        edge_ids = self.face_edges.ravel()
        face_ids = np.repeat(np.arange(self.n_faces, dtype=np.int64), 3)
        order = np.lexsort((face_ids, edge_ids))
        e, f = edge_ids[order], face_ids[order]
        if len(e) == 0:
            return _frozen(np.zeros((0, 2), np.int64))
        starts = np.flatnonzero(np.r_[True, e[1:] != e[:-1]])
        counts = np.diff(np.r_[starts, len(e)])
        pairs = [np.stack([f[starts[counts == 2]], f[starts[counts == 2] + 1]], axis=1)]
        for s, c in zip(starts[counts > 2], counts[counts > 2], strict=True):  # non-manifold
            group = f[s:s + c]
            i, j = np.triu_indices(c, 1)
            pairs.append(np.stack([group[i], group[j]], axis=1))
        adj = np.concatenate(pairs).astype(np.int64)
        adj = adj[adj[:, 0] != adj[:, 1]]
        adj = np.unique(np.sort(adj, axis=1), axis=0)
        return _frozen(adj.reshape(-1, 2))

    @cached_property
    def face_adjacency_matrix(self) -> scipy.sparse.csr_matrix:
        """(F, F) symmetric CSR matrix of ones where two faces share an edge."""
        a = self.face_adjacency
        n = self.n_faces
        data = np.ones(2 * len(a), dtype=np.int8)
        rows = np.r_[a[:, 0], a[:, 1]]
        cols = np.r_[a[:, 1], a[:, 0]]
        return scipy.sparse.csr_matrix((data, (rows, cols)), shape=(n, n))

    @cached_property
    def face_neighbors(self) -> list[np.ndarray]:
        """Per face, the sorted (k,) int64 indices of the faces sharing an edge with it."""
        m = self.face_adjacency_matrix
        return [m.indices[m.indptr[i]:m.indptr[i + 1]].astype(np.int64)
                for i in range(self.n_faces)]

    @cached_property
    def total_area(self) -> float:
        """Sum of the face areas, m^2."""
        return float(self.face_areas.sum())

    @cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 [min, max] corners of the axis-aligned bounding box, metres."""
        if self.n_vertices == 0:
            return _frozen(np.zeros((2, 3)))
        return _frozen(np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)]))

    def to_open3d(self) -> o3d.geometry.TriangleMesh:
        """An open3d TriangleMesh with the same vertex and face order (and triangle normals)."""
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(np.array(self.vertices)),
            o3d.utility.Vector3iVector(self.faces.astype(np.int32)))
        mesh.triangle_normals = o3d.utility.Vector3dVector(np.array(self.face_normals))
        return mesh

    def submesh(self, face_ids: Sequence[int] | np.ndarray) -> PartMesh:
        """The mesh of the given faces (in the given order), unused vertices dropped.

        Kept vertices stay in their original relative order.
        """
        ids = np.asarray(face_ids, dtype=np.int64).reshape(-1)
        sub = self.faces[ids]
        used = np.unique(sub)
        remap = np.full(self.n_vertices, -1, np.int64)
        remap[used] = np.arange(len(used))
        return PartMesh(self.vertices[used], remap[sub], self.name)

    def transformed(self, T: np.ndarray) -> PartMesh:
        """The mesh with vertices mapped by the (4, 4) homogeneous transform ``T``."""
        T = np.asarray(T, dtype=np.float64)
        return PartMesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.faces, self.name)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@contextlib.contextmanager
def _quiet_native_output() -> Iterator[None]:
    """Silence open3d's C++ prints (warnings go to stdout, RPly errors to stderr)."""
    prev = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    saved = []
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        devnull = os.open(os.devnull, os.O_WRONLY)
        for fd in (1, 2):
            saved.append((fd, os.dup(fd)))
            os.dup2(devnull, fd)
        os.close(devnull)
    except OSError:  # pragma: no cover - no real file descriptors (embedded interpreter)
        pass
    try:
        yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        o3d.utility.set_verbosity_level(prev)


def _merge_duplicate_vertices(vertices: np.ndarray, faces: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices (STL stores a triangle soup); keeps first-occurrence order."""
    if len(vertices) == 0:
        return vertices, faces
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inverse.reshape(-1)][faces]


def _first_bytes(path: Path, n: int) -> bytes:
    with path.open('rb') as fh:
        return fh.read(n)


def _ply_header_counts(path: Path) -> dict[str, int]:
    """Element counts declared in a PLY header ({'vertex': V, 'face': F}); {} if unreadable."""
    counts: dict[str, int] = {}
    try:
        with path.open('rb') as fh:
            for _ in range(200):
                line = fh.readline(512).decode('ascii', 'replace').split()
                if not line or line[0] == 'end_header':
                    break
                if line[0] == 'element' and len(line) == 3 and line[2].isdigit():
                    counts[line[1]] = int(line[2])
    except OSError:
        return {}
    return counts


def load_mesh(path: str | os.PathLike, validate: bool = True, name: str | None = None
              ) -> PartMesh:
    """Load an STL, OBJ or PLY file (metres) with open3d; faces keep the file's order.

    PLY keeps the file's vertex order exactly (the prepared-part format). STL vertices (a
    triangle soup) are merged where bit-identical, in first-use order; open3d's OBJ reader also
    numbers vertices in first-use order (unused vertices dropped). Only triangles are read.

    Args:
        path: the mesh file.
        validate: run :func:`validate_mesh` (raises on any problem).
        name: the mesh name; default the file stem.

    Raises:
        MeshError: missing file, unknown extension, unreadable or empty file, or (with
            ``validate``) any problem :func:`validate_mesh` finds. The message starts with the
            path.
    """
    p = Path(path)
    src = str(p)
    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise MeshError(f'{src}: unknown mesh file extension {p.suffix!r} '
                        f'(expected one of {", ".join(MESH_EXTENSIONS)})')
    if p.is_dir():
        raise MeshError(f'{src}: is a directory, not a mesh file')
    if not p.is_file():
        raise MeshError(f'{src}: mesh file not found')
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise MeshError(f'{src}: cannot read mesh file: {exc.strerror}') from None
    if size == 0:
        raise MeshError(f'{src}: mesh file is empty (0 bytes)')
    if not os.access(p, os.R_OK):
        raise MeshError(f'{src}: cannot read mesh file: permission denied')
    if ext == '.ply' and _first_bytes(p, 3) != b'ply':
        raise MeshError(f"{src}: cannot parse PLY file: it does not start with 'ply'")
    if ext == '.obj' and _obj_has_polygons(p):
        vertices, faces = _read_obj_polygons(p)       # open3d reads no polygon faces
        mesh = PartMesh(vertices, faces, name if name is not None else p.stem)
        if validate:
            validate_mesh(mesh, src)
        return mesh
    with _quiet_native_output():
        try:
            raw = o3d.io.read_triangle_mesh(src, enable_post_processing=False,
                                            print_progress=False)
        except Exception as exc:  # open3d raises RuntimeError on some malformed files
            raise MeshError(f'{src}: cannot parse {ext[1:].upper()} file: {exc}') from None
    vertices = np.asarray(raw.vertices, dtype=np.float64)
    faces = np.asarray(raw.triangles, dtype=np.int64)
    if len(vertices) == 0 and len(faces) == 0:
        raise MeshError(f'{src}: no vertices or triangles read: empty mesh, or not a valid '
                        f'{ext[1:].upper()} file')
    if ext == '.ply':
        declared = _ply_header_counts(p)
        for element, got in (('vertex', len(vertices)), ('face', len(faces))):
            if element in declared and declared[element] != got:
                raise MeshError(f'{src}: cannot parse PLY file: header declares '
                                f'{declared[element]} {element} elements, read {got} '
                                '(truncated or malformed data)')
    if ext == '.stl':
        vertices, faces = _merge_duplicate_vertices(vertices, faces)
    mesh = PartMesh(vertices, faces, name if name is not None else p.stem)
    if validate:
        validate_mesh(mesh, src)
    return mesh


def _obj_has_polygons(path: Path) -> bool:
    """True when an OBJ file has a face with more than three vertices (a quad, a polygon)."""
    try:
        with path.open('rb') as fh:
            for line in fh:
                if line.startswith(b'f ') and len(line.split()) > 4:
                    return True
    except OSError as exc:
        raise MeshError(f'{path}: cannot read mesh file: {exc.strerror}') from None
    return False


def _read_obj_polygons(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read an OBJ's ``v`` and ``f`` records (numpy only), fan-triangulating every polygon.

    Vertices are numbered in first-use order, unused ones dropped (as open3d's OBJ reader
    does for triangles); ``f`` entries may be ``i``, ``i/t``, ``i//n`` or ``i/t/n``, 1-based
    or negative (relative). Polygon ``a b c d ...`` of the file becomes the triangles
    ``(a, b, c), (a, c, d), ...`` in order.

    Raises:
        MeshError: a malformed record, naming the file and line.
    """
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    try:
        text = path.read_text(errors='replace')
    except OSError as exc:
        raise MeshError(f'{path}: cannot read mesh file: {exc.strerror}') from None
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == 'v':
                verts.append([float(x) for x in parts[1:4]])
                if len(verts[-1]) != 3:
                    raise ValueError('a vertex needs 3 coordinates')
            elif parts[0] == 'f':
                idx = []
                for tok in parts[1:]:
                    i = int(tok.split('/')[0])
                    idx.append(i - 1 if i > 0 else len(verts) + i)
                if len(idx) < 3:
                    raise ValueError('a face needs at least 3 vertices')
                tris += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
        except ValueError as exc:
            raise MeshError(f'{path}: cannot parse OBJ file: line {lineno}: {exc}') from None
    if not verts or not tris:
        raise MeshError(f'{path}: no vertices or triangles read: empty mesh, or not a valid '
                        'OBJ file')
    v, f = np.asarray(verts, np.float64), np.asarray(tris, np.int64)
    if ((f < 0) | (f >= len(v))).any():
        k = int(np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))[0])
        raise MeshError(f'{path}: cannot parse OBJ file: triangle {k} indexes a vertex out of '
                        f'range (the file has {len(v)} vertices)')
    used, first = np.unique(f.ravel(), return_index=True)
    used = used[np.argsort(first)]                     # first-use order
    remap = np.full(len(v), -1, np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def save_mesh(mesh: PartMesh, path: str | os.PathLike) -> None:
    """Write the mesh with open3d; PLY (binary, float64) keeps vertex and face order exactly.

    The format follows the extension (.ply, .obj, .stl); no extension means .ply. STL stores a
    triangle soup (vertices are merged again on load); OBJ is text and may round coordinates.
    Parent folders are created.

    Raises:
        MeshError: unknown extension or the file cannot be written.
    """
    p = Path(path)
    if p.suffix == '':
        p = p.with_suffix('.ply')
    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise MeshError(f'{p}: unknown mesh file extension {p.suffix!r} '
                        f'(expected one of {", ".join(MESH_EXTENSIONS)})')
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MeshError(f'{p}: cannot create folder: {exc.strerror}') from None
    with _quiet_native_output():
        ok = o3d.io.write_triangle_mesh(str(p), mesh.to_open3d(), write_ascii=(ext == '.obj'),
                                        compressed=False, write_vertex_normals=False,
                                        write_vertex_colors=False, write_triangle_uvs=False,
                                        print_progress=False)
    if not ok:
        raise MeshError(f'{p}: cannot write mesh file')


def validate_mesh(mesh: PartMesh, source: str) -> None:
    """Check that the mesh is usable as a part; raise on the first problem found.

    Checks, in order: not empty; all vertices finite; face indices in range; scale (bounding-box
    diagonal <= 5 m, largest extent >= 1 cm); no degenerate face (repeated index or zero area);
    no non-manifold edge (shared by more than two faces); consistent winding (no two faces
    traverse a shared edge in the same direction).

    Raises:
        MeshError: the message starts with ``source`` and names the problem, the offending
            vertex / face / edge and how many there are.
    """
    v, f = mesh.vertices, mesh.faces
    if len(f) == 0 or len(v) == 0:
        raise MeshError(f'{source}: empty mesh ({len(v)} vertices, {len(f)} triangles)')
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if len(bad):
        raise MeshError(f'{source}: vertex {bad[0]} is not finite ({_fmt(v[bad[0]])}); '
                        f'{len(bad)} non-finite (NaN/inf) vertices')
    bad = np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))
    if len(bad):
        raise MeshError(f'{source}: face {bad[0]} indexes a vertex out of range '
                        f'{f[bad[0]].tolist()} (mesh has {len(v)} vertices); '
                        f'{len(bad)} such faces')
    used = v[np.unique(f)]
    extent = used.max(axis=0) - used.min(axis=0)
    diag = float(np.linalg.norm(extent))
    if diag > MAX_DIAGONAL:
        raise MeshError(f'{source}: bounding box {_fmt(extent)} (diagonal {diag:.4g}) is over '
                        f'{MAX_DIAGONAL:g} m: is the mesh in millimetres? Parts must be in metres '
                        '(prepare_part --scale 0.001 converts millimetres)')
    if extent.max() < MIN_EXTENT:
        raise MeshError(f'{source}: bounding box {_fmt(extent)} is under {MIN_EXTENT * 100:g} cm '
                        'in every direction: metres expected (is the mesh scaled wrongly?)')
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    degenerate = repeated | (mesh.face_areas <= DEGENERATE_REL_AREA * diag ** 2)
    bad = np.flatnonzero(degenerate)
    if len(bad):
        why = 'repeats a vertex' if repeated[bad[0]] else 'has zero area'
        raise MeshError(f'{source}: {len(bad)} degenerate faces; face {bad[0]} '
                        f'{f[bad[0]].tolist()} {why}')
    counts = mesh.edge_face_counts
    bad = np.flatnonzero(counts > 2)
    if len(bad):
        a, b = mesh.edges[bad[0]]
        raise MeshError(f'{source}: {len(bad)} non-manifold edges; edge ({a}, {b}) is shared '
                        f'by {counts[bad[0]]} faces')
    directed = np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2)
    order = np.lexsort((directed[:, 1], directed[:, 0]))
    d = directed[order]
    same = np.flatnonzero((d[1:] == d[:-1]).all(axis=1))
    if len(same):
        fa, fb = sorted((int(order[same[0]] // 3), int(order[same[0] + 1] // 3)))
        a, b = d[same[0]]
        raise MeshError(f'{source}: inconsistent winding: faces {fa} and {fb} both traverse '
                        f'edge ({a} -> {b}) in the same direction; {len(same)} such edges '
                        '(flip one side so all faces are counter-clockwise from the cleaned side)')


def flipped(mesh: PartMesh, face_ids: np.ndarray | None = None) -> PartMesh:
    """The mesh with the winding of ``face_ids`` (default all) reversed; face order, vertex
    order and so every patch id are kept (vertex 0 of each face stays first)."""
    f = np.array(mesh.faces)
    ids = np.arange(mesh.n_faces) if face_ids is None else np.asarray(face_ids, np.int64)
    f[ids] = f[ids][:, [0, 2, 1]]
    return PartMesh(mesh.vertices, f, mesh.name)


def inward_components(mesh: PartMesh) -> list[tuple[np.ndarray, float]]:
    """The closed components whose faces are all wound inwards: [(face ids, volume m^3)].

    A component (faces connected through shared edges) is closed when none of its edges is a
    boundary edge; its signed volume (divergence theorem, about the component's centroid) is
    positive when the normals point out of the enclosed material, as they must (a part is
    cleaned from outside its material). An open surface (a panel, a one-sheet bowl) encloses no
    volume: its winding says which side is cleaned and cannot be judged from the geometry.
    Needs a mesh that :func:`validate_mesh` accepts (consistent winding, manifold edges).
    """
    if mesh.n_faces == 0:
        return []
    n_comp, label = scipy.sparse.csgraph.connected_components(mesh.face_adjacency_matrix,
                                                              directed=False)
    boundary_edge = mesh.edge_face_counts == 1
    open_comp = np.zeros(n_comp, bool)
    open_comp[label[boundary_edge[mesh.face_edges].any(axis=1)]] = True
    out = []
    tri = mesh.vertices[mesh.faces]
    for c in np.flatnonzero(~open_comp):
        ids = np.flatnonzero(label == c)
        t = tri[ids] - tri[ids].reshape(-1, 3).mean(axis=0)
        volume = float(np.einsum('ij,ij->i', t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)
        if volume < 0:
            out.append((ids, volume))
    return out


def check_orientation(mesh: PartMesh, source: str, fix: bool = False
                      ) -> tuple[PartMesh, list[str]]:
    """Detect closed components wound inwards (:func:`inward_components`).

    Args:
        mesh: a mesh :func:`validate_mesh` accepts.
        source: the file or source name the messages start with.
        fix: flip them (returns the flipped mesh and one warning per component) instead of
            raising.

    Raises:
        MeshError: (``fix`` false) naming the source, the faces and what to do.
    """
    bad = inward_components(mesh)
    if not bad:
        return mesh, []
    n = sum(len(ids) for ids, _ in bad)
    what = (f'{n} of {mesh.n_faces} faces (faces {bad[0][0][0]}..., closed surface enclosing '
            f'{-bad[0][1] * 1e6:.4g} cm^3) are wound inwards: their normals point into the '
            'material, so the camera sees their back sides')
    if not fix:
        raise MeshError(f'{source}: {what}; re-run prepare_part on the source mesh (it flips '
                        'them) or reverse the face winding')
    out = flipped(mesh, np.concatenate([ids for ids, _ in bad]))
    return out, [f'{source}: {what}: flipped them (face order and patch ids kept)']


def _fmt(x: np.ndarray) -> str:
    return '[' + ', '.join(f'{float(c):.6g}' for c in x) + ']'


def estimate_subdivided_faces(mesh: PartMesh, max_area: float) -> int:
    """About how many faces :func:`subdivide_to_area` makes of ``mesh`` at ``max_area`` (m^2).

    Each round halves a too-large face (its longest side is split), so a face of area a ends
    as about 2^ceil(log2(a / max_area)) faces; the neighbours' conforming splits add a little
    more (measured on the cell's parts: within 2 %). Costs O(F), no subdivision.
    """
    if not np.isfinite(max_area) or max_area <= 0:
        raise ValueError(f'{mesh.name}: max_area must be a positive number of m^2, '
                         f'got {max_area!r}')
    ratio = np.asarray(mesh.face_areas, np.float64) / max_area
    rounds = np.ceil(np.log2(np.maximum(ratio, 1.0)))
    return int(np.minimum(np.exp2(np.minimum(rounds, 200.0)), 1e300).sum())


def subdivide_to_area(mesh: PartMesh, max_area: float, max_rounds: int = 64,
                      project: Callable[[np.ndarray], np.ndarray] | None = None,
                      progress: Callable[[int, int], None] | None = None) -> PartMesh:
    """Split faces until every face area is at most ``max_area`` (m^2); deterministic.

    Each round marks the longest edge of every too-large face and splits every marked edge at
    its midpoint in all faces that share it (red-green refinement: a face with 1, 2 or 3 marked
    sides becomes 2, 3 or 4 triangles), so the mesh stays conforming (no T-junctions) and the
    winding is kept. Children follow their parent's position in the face order; new vertices
    are appended in edge order. A face already small enough can still be split when a
    neighbour splits their shared edge.

    Args:
        mesh: the input mesh (not modified).
        max_area: m^2, > 0.
        max_rounds: safety bound on refinement rounds.
        project: optional map of the new edge midpoints (N, 3) -> (N, 3) onto the exact surface
            (the synthetic surfaces pass their formula); default: midpoints stay on the edge.
        progress: called after each round with (round, faces so far).

    Raises:
        ValueError: ``max_area`` not positive/finite, or the mesh does not converge (e.g. NaN).
    """
    if not np.isfinite(max_area) or max_area <= 0:
        raise ValueError(f'{mesh.name}: max_area must be a positive number of m^2, '
                         f'got {max_area!r}')
    current = mesh
    for k in range(max_rounds):
        if current.n_faces == 0 or not (current.face_areas > max_area).any():
            return current
        current = _refine_once(current, current.face_areas > max_area, project)
        if progress is not None:
            progress(k + 1, current.n_faces)
    raise ValueError(f'{mesh.name}: subdivision to {max_area:g} m^2 did not converge in '
                     f'{max_rounds} rounds')


def _refine_once(mesh: PartMesh, too_big: np.ndarray,
                 project: Callable[[np.ndarray], np.ndarray] | None) -> PartMesh:
    """One red-green refinement round splitting the longest side of each ``too_big`` face."""
    v, f = mesh.vertices, mesh.faces
    fe = mesh.face_edges                                       # (F, 3) side k: f[k] -> f[k+1]
    tri = v[f]
    side_len = np.linalg.norm(np.roll(tri, -1, axis=1) - tri, axis=2)   # (F, 3)
    longest = np.argmax(side_len, axis=1)                      # ties: first side, deterministic
    marked = np.zeros(len(mesh.edges), bool)
    marked[fe[too_big, longest[too_big]]] = True
    edge_ids = np.flatnonzero(marked)
    mid_id = np.full(len(mesh.edges), -1, np.int64)
    mid_id[edge_ids] = len(v) + np.arange(len(edge_ids))
    e = mesh.edges[edge_ids]
    midpoints = 0.5 * (v[e[:, 0]] + v[e[:, 1]])
    if project is not None:
        midpoints = np.asarray(project(midpoints), dtype=np.float64).reshape(-1, 3)
    new_v = np.concatenate([v, midpoints])

    m = marked[fe]                                             # (F, 3) side marked?
    n_marked = m.sum(axis=1)
    mids = mid_id[fe]                                          # (F, 3) midpoint of side k
    # Rotate each face so that: 1 marked -> side 0 marked; 2 marked -> side 2 unmarked.
    rot = np.zeros(len(f), np.int64)
    one = n_marked == 1
    rot[one] = np.argmax(m[one], axis=1)
    two = n_marked == 2
    rot[two] = (np.argmin(m[two], axis=1) + 1) % 3
    idx = (np.arange(3)[None, :] + rot[:, None]) % 3
    rf = np.take_along_axis(f, idx, axis=1)
    rm = np.take_along_axis(mids, idx, axis=1)
    a, b, c = rf[:, 0], rf[:, 1], rf[:, 2]
    m0, m1, m2 = rm[:, 0], rm[:, 1], rm[:, 2]

    parts = []   # (parent ids, child slot, (n, 3) faces)
    zero = np.flatnonzero(n_marked == 0)
    parts.append((zero, 0, f[zero]))
    i = np.flatnonzero(one)            # side a->b split at m0
    parts += [(i, 0, np.stack([a[i], m0[i], c[i]], 1)),
              (i, 1, np.stack([m0[i], b[i], c[i]], 1))]
    i = np.flatnonzero(two)            # sides a->b (m0), b->c (m1) split; c->a kept
    parts.append((i, 0, np.stack([m0[i], b[i], m1[i]], 1)))
    # quad a, m0, m1, c: cut along the shorter diagonal (a-m1 or m0-c)
    d_am1 = np.linalg.norm(new_v[a[i]] - new_v[m1[i]], axis=1)
    d_m0c = np.linalg.norm(new_v[m0[i]] - new_v[c[i]], axis=1)
    use_a = d_am1 <= d_m0c
    q1 = np.where(use_a[:, None], np.stack([a[i], m0[i], m1[i]], 1),
                  np.stack([a[i], m0[i], c[i]], 1))
    q2 = np.where(use_a[:, None], np.stack([a[i], m1[i], c[i]], 1),
                  np.stack([m0[i], m1[i], c[i]], 1))
    parts += [(i, 1, q1), (i, 2, q2)]
    i = np.flatnonzero(n_marked == 3)  # 1-to-4
    parts += [(i, 0, np.stack([a[i], m0[i], m2[i]], 1)),
              (i, 1, np.stack([m0[i], b[i], m1[i]], 1)),
              (i, 2, np.stack([m2[i], m1[i], c[i]], 1)),
              (i, 3, np.stack([m0[i], m1[i], m2[i]], 1))]
    parent = np.concatenate([p[0] for p in parts])
    slot = np.concatenate([np.full(len(p[0]), p[1]) for p in parts])
    new_f = np.concatenate([p[2] for p in parts])
    order = np.lexsort((slot, parent))
    return PartMesh(new_v, new_f[order], mesh.name)
