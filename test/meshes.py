"""Small meshes shared by the tests (imported as ``from meshes import ...``; conftest puts
test/ on sys.path)."""
import numpy as np

from cleaning_cell.core.geometry.mesh import PartMesh


def flat_grid(nx: int = 30, ny: int = 20, cell: float = 0.01) -> PartMesh:
    """Flat grid in z = 0 centred at the origin, nx x ny squares of ``cell`` m, each split
    into two counter-clockwise triangles: the cleaned side is +z."""
    xs = (np.arange(nx + 1) - nx / 2) * cell
    ys = (np.arange(ny + 1) - ny / 2) * cell
    X, Y = np.meshgrid(xs, ys, indexing='ij')
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange(V.shape[0]).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                        np.stack([a, c, d], -1).reshape(-1, 3)])
    return PartMesh(V, F, 'grid')
