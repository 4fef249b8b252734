"""Renumbering nodes and elements for memory locality (what an explicit step's gathers read).

An explicit step reads each element's nodal displacements and each node's element forces
(``tiknee.solver.kernels``). When elements that share nodes, and nodes that share elements, lie
close together in memory, those reads come from cache; when they lie a mesh layer apart (the
row-by-row order of a structured generator), each read is a new cache line. Sorting nodes along a
Morton (Z-order) curve of their coordinates keeps neighbours in space near in memory in all three
directions at once; sorting elements by their lowest new node id then visits them in the same
sweep. On the 1e6-element T4 box of ``scenarios/bench_elements.py`` (2-core CPU, both orders in
one run) one float64 neo-Hookean element update took 38.0 ms in this order against 49.0 ms in the
generator's (force kernel 28.7 against 33.3 ms, gather 9.3 against 15.6 ms); below about 1e5
elements the arrays stay in cache and the order hardly matters.

The renumbering changes no physics: every element keeps its nodes and every surface its facets.
Sums over a node's elements then run in another order, so results agree with those of the original
numbering to rounding, not bitwise (each numbering is itself reproducible run to run).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import ElementBlock, Mesh, Surface

MORTON_BITS = 10  # per axis: 1024 cells along the longest side; ties keep their old order


@dataclass(frozen=True, eq=False)
class Renumbering:
    """A renumbered mesh and the maps back to the original numbering.

    Attributes
    ----------
    mesh : Mesh
        The renumbered mesh.
    node_order : numpy.ndarray
        (n_nodes,) int64: new node i is original node ``node_order[i]``; node data of the original
        numbering become ``data[node_order]``.
    node_new_id : numpy.ndarray
        (n_nodes,) int64, the inverse map: original node j is new node ``node_new_id[j]``.
    element_order : dict[str, numpy.ndarray]
        Per part, (n_elem,) int64: new element e is original element ``element_order[part][e]``;
        per-element data (fibre axes, for example) become ``data[element_order[part]]``.
    """

    mesh: Mesh
    node_order: np.ndarray
    node_new_id: np.ndarray
    element_order: dict[str, np.ndarray]


def morton_codes(points: np.ndarray, bits: int = MORTON_BITS) -> np.ndarray:
    """(n,) int64 Morton codes of points quantised to ``2**bits`` cells along the longest side of
    their bounding box (the same cell size on every axis)."""
    p = np.asarray(points, dtype=np.float64)
    if p.size == 0:
        return np.zeros(0, dtype=np.int64)
    lo = p.min(axis=0)
    extent = float(np.ptp(p, axis=0).max())
    scale = (2**bits - 1) / extent if extent > 0 else 0.0
    q = np.floor((p - lo) * scale).astype(np.int64)
    code = np.zeros(len(p), dtype=np.int64)
    for b in range(bits):
        for d in range(3):
            code |= ((q[:, d] >> b) & 1) << (3 * b + d)
    return code


def locality_order(mesh: Mesh) -> Renumbering:
    """Renumber ``mesh``: nodes along a Morton curve, each block's elements by (lowest, highest)
    new node id; node sets and surfaces follow. The input mesh is unchanged."""
    node_order = np.argsort(morton_codes(mesh.nodes), kind="stable")
    new_id = np.empty_like(node_order)
    new_id[node_order] = np.arange(node_order.size)
    blocks, element_order = {}, {}
    for part, block in mesh.blocks.items():
        conn = new_id[block.conn]
        order = np.lexsort((conn.max(axis=1), conn.min(axis=1)))
        blocks[part] = ElementBlock(part, block.cell_type, conn[order])
        element_order[part] = order
    surfaces = {name: Surface(name, s.part, s.cell_type, new_id[s.facets]) for name, s in mesh.surfaces.items()}
    node_sets = {name: new_id[ids] for name, ids in mesh.node_sets.items()}  # Mesh sorts them
    return Renumbering(Mesh(mesh.nodes[node_order], blocks, node_sets, surfaces), node_order, new_id, element_order)


def median_node_span(mesh: Mesh) -> float:
    """Median over all elements of (highest - lowest node id): how far apart in memory an
    element's nodes typically lie, the measure :func:`locality_order` improves. A structured
    box in generator order gives about one layer of nodes (3193 for the 55^3-cell box of
    ``scenarios/bench_elements.py``), the Morton order 87. (The mean is no measure here: the
    Morton curve's rare jumps between octants are as large as the whole mesh.)"""
    spans = [np.ptp(b.conn, axis=1) for b in mesh.blocks.values() if b.n_elements]
    return float(np.median(np.concatenate(spans))) if spans else 0.0
