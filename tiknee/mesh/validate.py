"""Mesh checks and element volumes.

`validate_mesh` gathers every problem it finds into one `MeshError`, naming the
part and the element ids (0-based within the part) or node ids, up to ten of
each with their count. Geometric tolerances are relative to the diagonal
``d`` of the nodes' bounding box: lengths ``rel_tol * d``, volumes
``rel_tol * d**3``.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .errors import MeshError

if TYPE_CHECKING:  # the checks take a Mesh; mesh.py imports them
    from .mesh import ElementBlock, Mesh

HEX_NATURAL = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)
"""(8, 3) natural coordinates of the hexahedron nodes, VTK order."""

_SHOW = 10


def hex_shape_gradients(xi: np.ndarray) -> np.ndarray:
    """Trilinear shape-function derivatives ``dN_a / dxi_j``.

    Parameters
    ----------
    xi : numpy.ndarray
        (n_point, 3) natural coordinates.

    Returns
    -------
    numpy.ndarray
        (n_point, 8, 3) float64.
    """
    xi = np.asarray(xi, dtype=np.float64)
    factors = 1.0 + xi[:, None, :] * HEX_NATURAL[None, :, :]  # (n_point, 8, 3)
    out = np.empty_like(factors)
    for j in range(3):
        others = [k for k in range(3) if k != j]
        out[:, :, j] = 0.125 * HEX_NATURAL[:, j] * factors[:, :, others[0]] * factors[:, :, others[1]]
    return out


def hex_jacobian_dets(nodes: np.ndarray, conn: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """(n_elem, n_point) float64 ``det(dx/dxi)`` of hexahedra at natural points `xi` (n_point, 3)."""
    x = np.asarray(nodes, dtype=np.float64)[conn]  # (n_elem, 8, 3)
    jac = np.einsum("eai,paj->epij", x, hex_shape_gradients(xi))  # (n_elem, n_point, 3, 3)
    return np.linalg.det(jac)


def tet_signed_volumes(nodes: np.ndarray, conn: np.ndarray) -> np.ndarray:
    """(n_elem,) float64 signed tetra volumes, mm^3: ``(x1-x0) . ((x2-x0) x (x3-x0)) / 6``."""
    x = np.asarray(nodes, dtype=np.float64)[conn]  # (n_elem, 4, 3)
    a, b, c = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]
    return np.einsum("ei,ei->e", a, np.cross(b, c)) / 6.0


def element_volumes(nodes: np.ndarray, block: ElementBlock) -> np.ndarray:
    """Signed element volumes of a block.

    Parameters
    ----------
    nodes : numpy.ndarray
        (n_nodes, 3) float64 coordinates, mm.
    block : ElementBlock
        Tetra (exact) or hexahedron (2x2x2 Gauss, exact for trilinear maps) block.

    Returns
    -------
    numpy.ndarray
        (n_elem,) float64 volumes, mm^3; negative for inverted elements.
    """
    if block.cell_type == "tetra":
        return tet_signed_volumes(nodes, block.conn)
    return hex_jacobian_dets(nodes, block.conn, HEX_NATURAL / np.sqrt(3.0)).sum(axis=1)


def _ids(ids: np.ndarray) -> str:
    ids = np.asarray(ids)
    items = ", ".join(str(x.tolist()) for x in ids[:_SHOW]) + (", ..." if len(ids) > _SHOW else "")
    return f"[{items}] ({len(ids)} in all)"


def _vals(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in np.asarray(values)[:_SHOW]) + (", ...]" if len(values) > _SHOW else "]")


def _parts_using(mesh: Mesh, ids: np.ndarray) -> str:
    parts = [p for p, b in mesh.blocks.items() if np.isin(b.conn, ids).any()]
    return f"used by parts {parts}" if parts else "used by no part"


def _check_block(nodes: np.ndarray, block: ElementBlock, vol_tol: float, geometry: bool) -> list[str]:
    conn, n = block.conn, len(nodes)
    where = f"part {block.part!r} ({block.cell_type})"
    bad = (conn < 0) | (conn >= n)
    rows = np.flatnonzero(bad.any(axis=1))
    if rows.size:
        return [
            f"{where}: element ids {_ids(rows)} have node indices outside [0, {n}): "
            f"{conn[bad][:_SHOW].tolist()}"
        ]
    problems = []
    srt = np.sort(conn, axis=1)
    repeats = (srt[:, 1:] == srt[:, :-1]).any(axis=1)
    if repeats.any():
        problems.append(f"{where}: degenerate, element ids {_ids(np.flatnonzero(repeats))} repeat a node")
    if not geometry:
        return problems
    ok = ~repeats
    if block.cell_type == "tetra":
        measure = tet_signed_volumes(nodes, conn)
        label, flat_tol = "signed volume", vol_tol
    else:
        # Corner Jacobians of a cube are volume / 8.
        measure = hex_jacobian_dets(nodes, conn, HEX_NATURAL).min(axis=1)
        label, flat_tol = "min corner Jacobian det", vol_tol / 8.0
    volume = element_volumes(nodes, block)
    flat = ok & ((np.abs(measure) <= flat_tol) | (np.abs(volume) <= vol_tol))
    inverted = ok & ~flat & (measure < 0)
    if inverted.any():
        idx = np.flatnonzero(inverted)
        problems.append(f"{where}: inverted, element ids {_ids(idx)} have {label} < 0: {_vals(measure[idx])}")
    if flat.any():
        idx = np.flatnonzero(flat)
        problems.append(
            f"{where}: degenerate, element ids {_ids(idx)} have |{label}| <= {flat_tol:.3g} mm^3 "
            f"or |volume| <= {vol_tol:.3g} mm^3: {_vals(measure[idx])}"
        )
    return problems


def validate_mesh(mesh: Mesh, rel_tol: float = 1e-9, interface_nodes: np.ndarray | None = None) -> None:
    """Check a mesh and raise one `MeshError` listing every problem found.

    Checks: finite coordinates; connectivity in range; no element repeating a
    node; no inverted element (tetra signed volume < 0, hexahedron corner
    Jacobian < 0); no degenerate element (``|volume| <= rel_tol * d**3``, or a
    hex corner Jacobian within ``rel_tol * d**3 / 8`` of zero); no duplicate
    nodes (distinct ids of one part closer than ``rel_tol * d``; coincident nodes of different parts
    are interfaces); no unused nodes; node
    sets and surfaces refer to existing nodes and parts.

    Parameters
    ----------
    mesh : Mesh
        Mesh to check.
    rel_tol : float
        Tolerance relative to the bounding-box diagonal ``d`` (lengths) or ``d**3`` (volumes).
    interface_nodes : array of node ids, optional
        Nodes of interfaces the model declares (tie and contact surfaces, coupled node sets):
        coincident nodes of different parts of which one is among them are not warned about.

    Raises
    ------
    MeshError
        With one line per problem.
    """
    nodes, n = mesh.nodes, mesh.n_nodes
    problems = []
    finite = np.isfinite(nodes).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        problems.append(f"non-finite (NaN/inf) coordinates at node ids {_ids(bad)}, {_parts_using(mesh, bad)}")
    geometry = bool(finite.all()) and n > 0
    diag = float(np.linalg.norm(np.ptp(nodes[finite], axis=0))) if finite.any() else 0.0
    vol_tol = rel_tol * diag**3
    used = np.zeros(n, dtype=bool)
    for block in mesh.blocks.values():
        problems += _check_block(nodes, block, vol_tol, geometry)
        conn = block.conn
        used[conn[(conn >= 0) & (conn < n)]] = True
    if geometry:
        pairs = cKDTree(nodes).query_pairs(r=rel_tol * diag, output_type="ndarray")
        if len(pairs):
            # coincident nodes of different parts are interfaces (to tie or contact): a warning, not
            # an error; pairs within a part, or with a node in no part, are errors
            part_sets = [np.zeros(n, dtype=bool) for _ in mesh.blocks]
            for mask, block in zip(part_sets, mesh.blocks.values()):
                c = block.conn
                mask[c[(c >= 0) & (c < n)]] = True
            same = ~used[pairs[:, 0]] | ~used[pairs[:, 1]]
            for mask in part_sets:
                same |= mask[pairs[:, 0]] & mask[pairs[:, 1]]
            declared = np.zeros(n, dtype=bool)
            if interface_nodes is not None:
                ids = np.asarray(interface_nodes, dtype=np.int64).ravel()
                declared[ids[(ids >= 0) & (ids < n)]] = True
            undeclared = ~same & ~declared[pairs[:, 0]] & ~declared[pairs[:, 1]]
            if undeclared.any():
                warnings.warn(f"{int(undeclared.sum())} pairs of coincident nodes belong to different parts, e.g. "
                              f"{_ids(pairs[undeclared])}: an interface to tie or contact, or to merge with "
                              "tiknee.mesh.merge_coincident_nodes", stacklevel=3)
            pairs = pairs[same]
        if len(pairs):
            pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
            problems.append(
                f"duplicate nodes within {rel_tol * diag:.3g} mm, node id pairs {_ids(pairs)}, "
                f"{_parts_using(mesh, pairs.ravel())}; see tiknee.mesh.merge_coincident_nodes"
            )
    if n and not used.all():
        problems.append(f"unused nodes (in no element) at node ids {_ids(np.flatnonzero(~used))}")
    for name, ids in mesh.node_sets.items():
        bad = ids[(ids < 0) | (ids >= n)]
        if bad.size:
            problems.append(f"node set {name!r} refers to nonexistent node ids {_ids(bad)} (mesh has {n} nodes)")
    for name, surf in mesh.surfaces.items():
        if surf.part not in mesh.blocks:
            problems.append(f"surface {name!r} refers to nonexistent part {surf.part!r} (parts: {list(mesh.blocks)})")
            continue
        bad = (surf.facets < 0) | (surf.facets >= n)
        if bad.any():
            problems.append(
                f"surface {name!r} of part {surf.part!r}: facet ids {_ids(np.flatnonzero(bad.any(axis=1)))} "
                f"refer to nonexistent node ids {np.unique(surf.facets[bad])[:_SHOW].tolist()}"
            )
            continue
        foreign = np.setdiff1d(surf.nodes, mesh.blocks[surf.part].conn)
        if foreign.size:
            problems.append(f"surface {name!r} uses node ids {_ids(foreign)} that no element of part {surf.part!r} has")
    if problems:
        raise MeshError("invalid mesh:\n  " + "\n  ".join(problems))

