"""Structured box meshes and random node distortion, for tests and verification.

Both generators number node ``(i, j, k)`` of the grid as
``i + (nx + 1) * (j + (ny + 1) * k)`` and add node sets and outward surfaces
``"xmin"``, ``"xmax"``, ``"ymin"``, ``"ymax"``, ``"zmin"``, ``"zmax"``.
"""

from __future__ import annotations

from itertools import permutations

import numpy as np

from .mesh import ElementBlock, Mesh, MeshError, unique_rows
from .validate import HEX_NATURAL, hex_jacobian_dets, tet_signed_volumes

FACE_NAMES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")
"""Names of the node sets and surfaces on the six faces of a box, axis-major."""

_CUBE = ((HEX_NATURAL + 1) / 2).astype(np.int64)  # (8, 3) corner offsets of a grid cell, VTK order

_EDGES = {
    "tetra": np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]),
    "hexahedron": np.array(
        [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
    ),
}


def _kuhn_tets() -> np.ndarray:
    """(6, 4) local corners (into `_CUBE`) of the Kuhn split along the 000-111 diagonal, positive."""
    corner = {tuple(c): a for a, c in enumerate(_CUBE.tolist())}
    tets = []
    for perm in permutations(range(3)):
        path = [np.zeros(3, dtype=np.int64)]
        for axis in perm:
            path.append(path[-1] + np.eye(3, dtype=np.int64)[axis])
        tets.append([corner[tuple(p.tolist())] for p in path])
    tets = np.array(tets)
    flip = tet_signed_volumes(_CUBE.astype(np.float64), tets) < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    return tets


def _grid(shape: tuple[int, int, int], size: tuple[float, float, float], origin: tuple[float, float, float]):
    """Node coordinates (n_nodes, 3) and cell corner ids (n_cell, 8) of a structured box."""
    shape_arr = np.asarray(shape)
    if shape_arr.shape != (3,) or shape_arr.dtype.kind not in "iu" or (shape_arr < 1).any():
        raise MeshError(f"box: shape = {shape!r}, but expected three ints >= 1 (nx, ny, nz)")
    size_arr = np.asarray(size, dtype=np.float64)
    if size_arr.shape != (3,) or not (np.isfinite(size_arr).all() and (size_arr > 0).all()):
        raise MeshError(f"box: size = {size!r}, but expected three finite lengths > 0 mm (Lx, Ly, Lz)")
    origin_arr = np.asarray(origin, dtype=np.float64)
    if origin_arr.shape != (3,) or not np.isfinite(origin_arr).all():
        raise MeshError(f"box: origin = {origin!r}, but expected three finite coordinates in mm")
    nx, ny, nz = (int(v) for v in shape_arr)
    return _grid_from_axes([o + np.linspace(0.0, s, n + 1) for o, s, n in zip(origin_arr, size_arr, (nx, ny, nz))])


def _grid_from_axes(axes):
    """Nodes and hexahedron corner ids of the tensor grid of three increasing coordinate arrays."""
    nx, ny, nz = (len(a) - 1 for a in axes)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)  # (nx+1, ny+1, nz+1, 3)
    nodes = grid.transpose(2, 1, 0, 3).reshape(-1, 3)
    i, j, k = (g.ravel() for g in np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"))
    offsets = _CUBE[:, 0] + (nx + 1) * (_CUBE[:, 1] + (ny + 1) * _CUBE[:, 2])  # (8,)
    base = i + (nx + 1) * (j + (ny + 1) * k)
    return nodes, base[:, None] + offsets[None, :]


def _add_box_faces(mesh: Mesh, part: str) -> None:
    lo, hi = mesh.nodes.min(axis=0), mesh.nodes.max(axis=0)
    tol = 1e-9 * float(np.linalg.norm(hi - lo))
    boundary = mesh.boundary_surface(part)
    for axis in range(3):
        for name, plane in zip(FACE_NAMES[2 * axis : 2 * axis + 2], (lo[axis], hi[axis])):
            ids = np.flatnonzero(np.abs(mesh.nodes[:, axis] - plane) <= tol)
            mesh.add_node_set(name, ids)
            mesh.add_surface(boundary.subset(np.isin(boundary.facets, ids).all(axis=1), name))


def box_hex(
    shape: tuple[int, int, int] = (1, 1, 1),
    size: tuple[float, float, float] = (1.0, 1.0, 1.0),
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    part: str = "block",
) -> Mesh:
    """Structured hexahedron mesh of an axis-aligned box.

    Parameters
    ----------
    shape : tuple of int
        Cells along x, y, z: (nx, ny, nz).
    size : tuple of float
        Edge lengths (Lx, Ly, Lz), mm.
    origin : tuple of float
        Corner with the smallest coordinates, mm.
    part : str
        Part name of the single element block.

    Returns
    -------
    Mesh
        ``nx * ny * nz`` hexahedra, with face node sets and surfaces (see `FACE_NAMES`).
    """
    nodes, cells = _grid(shape, size, origin)
    mesh = Mesh(nodes, {part: ElementBlock(part, "hexahedron", cells)})
    _add_box_faces(mesh, part)
    return mesh


def graded_axis(length: float, h_min: float, growth: float = 1.2, fine: float = 0.0) -> np.ndarray:
    """Coordinates 0..length (mm): cells of h_min up to ``fine``, then growing by ``growth``.

    The last cell is merged into its neighbour when it would be under half a cell, so sizes stay
    monotonic. For meshes graded towards a contact (Hertz, thin-layer tests).
    """
    if not (length > 0 and h_min > 0 and growth >= 1.0 and 0 <= fine <= length):
        raise MeshError(f"graded_axis: length={length}, h_min={h_min}, growth={growth}, fine={fine}: expected "
                        "length > 0, h_min > 0, growth >= 1, 0 <= fine <= length")
    x = list(np.arange(0.0, fine + 1e-12 * length, h_min))
    h = h_min
    while x[-1] < length - 1e-9 * length:
        if x[-1] > fine - 1e-12:
            h *= growth
        x.append(min(x[-1] + h, length))
    if len(x) > 2 and x[-1] - x[-2] < 0.5 * (x[-2] - x[-3]):
        x.pop(-2)
    return np.asarray(x)


def grid_hex(xs: np.ndarray, ys: np.ndarray, zs: np.ndarray, part: str = "block") -> Mesh:
    """Hexahedron mesh of the tensor grid of coordinate arrays (mm), with face sets and surfaces."""
    for name, a in (("xs", xs), ("ys", ys), ("zs", zs)):
        a = np.asarray(a, float)
        if a.ndim != 1 or a.size < 2 or not np.all(np.diff(a) > 0):
            raise MeshError(f"grid_hex: {name} must be an increasing 1-D array of at least 2 coordinates")
    nodes, cells = _grid_from_axes([np.asarray(a, float) for a in (xs, ys, zs)])
    mesh = Mesh(nodes, {part: ElementBlock(part, "hexahedron", cells)})
    _add_box_faces(mesh, part)
    return mesh


def box_tet(
    shape: tuple[int, int, int] = (1, 1, 1),
    size: tuple[float, float, float] = (1.0, 1.0, 1.0),
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    part: str = "block",
) -> Mesh:
    """Structured tetrahedron mesh of an axis-aligned box, 6 tetra per grid cell.

    Every cell is cut by the Kuhn (Freudenthal) split along its (0,0,0)-(1,1,1)
    diagonal; each square face is then halved along its own lowest-to-highest
    diagonal in both neighbouring cells, so the mesh is conforming.

    Parameters
    ----------
    shape, size, origin, part
        As for `box_hex`.

    Returns
    -------
    Mesh
        ``6 * nx * ny * nz`` positive tetra, with face node sets and surfaces.
    """
    nodes, cells = _grid(shape, size, origin)
    conn = cells[:, _kuhn_tets()].reshape(-1, 4)
    mesh = Mesh(nodes, {part: ElementBlock(part, "tetra", conn)})
    _add_box_faces(mesh, part)
    return mesh


def _shape_measure(nodes: np.ndarray, block: ElementBlock) -> np.ndarray:
    """(n_elem,) tetra signed volume or hexahedron minimum corner Jacobian determinant."""
    if block.cell_type == "tetra":
        return tet_signed_volumes(nodes, block.conn)
    return hex_jacobian_dets(nodes, block.conn, HEX_NATURAL).min(axis=1)


def _movable(mesh: Mesh, keep_boundary: bool) -> np.ndarray:
    """(n_nodes, 3) 0/1 mask of the displacement components a node may take."""
    allowed = np.ones((mesh.n_nodes, 3))
    faces = [mesh.boundary_surface(p) for p in mesh.blocks]
    boundary = np.unique(np.concatenate([s.nodes for s in faces])) if faces else np.zeros(0, np.int64)
    if keep_boundary:
        allowed[boundary] = 0.0
        return allowed
    # Facets two parts share are interfaces; their nodes stay, as do boundary nodes off the box faces.
    by_type: dict[str, list[np.ndarray]] = {}
    for s in faces:
        by_type.setdefault(s.cell_type, []).append(np.sort(s.facets, axis=1))
    interface = [np.zeros(0, np.int64)]
    for keys in by_type.values():
        keys = np.concatenate(keys)
        first, counts = unique_rows(keys)
        interface.append(keys[first[counts > 1]].ravel())
    lo, hi = mesh.nodes.min(axis=0), mesh.nodes.max(axis=0)
    tol = 1e-9 * float(np.linalg.norm(hi - lo))
    x = mesh.nodes[boundary]
    on_plane = (np.abs(x - lo) <= tol) | (np.abs(x - hi) <= tol)  # (n_boundary, 3)
    allowed[boundary] = np.where(on_plane.any(axis=1, keepdims=True), ~on_plane, 0.0)
    allowed[np.concatenate(interface)] = 0.0
    return allowed


def distort(mesh: Mesh, amplitude: float, seed: int = 0, keep_boundary: bool = True) -> Mesh:
    """Randomly move nodes, keeping every element positive and the outer shape.

    Each node moves by a random vector of length up to ``amplitude * h``,
    ``h`` the shortest element edge. With ``keep_boundary`` the boundary nodes
    of every part stay put; otherwise nodes on the faces of the bounding box
    slide within those faces (box edges and corners along their lines or not
    at all), while interface nodes and other boundary nodes stay put. Where a
    move would shrink an element's volume (tetra) or minimum corner Jacobian
    (hexahedron) below a tenth of its value, the moves of its nodes are halved
    until none does, so the result validates whenever the input does.

    Parameters
    ----------
    mesh : Mesh
        Source mesh with positive elements (unchanged).
    amplitude : float
        Largest move as a fraction of the shortest edge (0.3 is a strong distortion).
    seed : int
        Seed of `numpy.random.default_rng`.
    keep_boundary : bool
        Fix all boundary nodes (default) or let box-face nodes slide.

    Returns
    -------
    Mesh
        New mesh with the same blocks, node sets and surfaces.
    """
    if not (np.isfinite(amplitude) and amplitude >= 0):
        raise MeshError(f"distort: amplitude = {amplitude!r}, but expected a finite fraction >= 0")
    x0 = mesh.nodes
    before = {p: _shape_measure(x0, b) for p, b in mesh.blocks.items()}
    for p, m in before.items():
        if (m <= 0).any():
            bad = np.flatnonzero(m <= 0)[:10].tolist()
            raise MeshError(f"distort: part {p!r} has non-positive element ids {bad}; validate the mesh first")
    edges = [
        np.linalg.norm(np.diff(x0[b.conn[:, _EDGES[b.cell_type]]], axis=2), axis=-1).min()
        for b in mesh.blocks.values()
        if b.n_elements
    ]
    if not edges:
        return mesh.copy()
    rng = np.random.default_rng(seed)
    step = rng.uniform(-1.0, 1.0, size=x0.shape) * (amplitude * min(edges) / np.sqrt(3.0))
    step *= _movable(mesh, keep_boundary)
    scale = np.ones(mesh.n_nodes)
    while True:
        x = x0 + scale[:, None] * step
        bad = [b.conn[_shape_measure(x, b) < 0.1 * before[p]] for p, b in mesh.blocks.items()]
        bad_nodes = np.unique(np.concatenate([c.ravel() for c in bad]))
        if bad_nodes.size == 0:
            break
        scale[bad_nodes] *= 0.5
        scale[scale < 1e-6] = 0.0  # the original positions satisfy the bound, so this ends
    for p, b in mesh.blocks.items():
        assert (_shape_measure(x, b) > 0).all(), f"distort left part {p!r} with a non-positive element"
    return mesh.copy(nodes=x)
