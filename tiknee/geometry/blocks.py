"""Structured mapped blocks: the building blocks of the parametric knee (joined into one mesh by
:class:`tiknee.mesh.Assembly`).

A block is the image of the unit cube [0, 1]^3 under a smooth map x(s, t, r), meshed with a
tensor grid of (ns, nt, nr) hexahedra (or six tetrahedra per cell). Its six logical sides
("s0", "s1", "t0", "t1", "r0", "r1") are returned as outward quad facets so that surfaces
(contact, tie, attachment) can be named by side. No Taichi here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..mesh import MeshError
from ..mesh.generate import _CUBE, _kuhn_tets
from ..mesh.validate import HEX_NATURAL, hex_jacobian_dets, tet_signed_volumes

# corners (into _CUBE order) of the hexahedron faces on each logical side, outward for a
# positively oriented cell: the same faces as CELL_FACES["hexahedron"] in tiknee.mesh
_SIDE_FACES = {"r0": [0, 3, 2, 1], "r1": [4, 5, 6, 7], "t0": [0, 1, 5, 4], "s1": [1, 2, 6, 5],
               "t1": [2, 3, 7, 6], "s0": [3, 0, 4, 7]}


@dataclass
class Block:
    """Nodes (n, 3) mm, hexahedron cells (m, 8), and outward quad facets per logical side."""

    nodes: np.ndarray
    cells: np.ndarray
    sides: dict[str, np.ndarray]
    shape: tuple[int, int, int]

    def node_index(self, i, j, k):
        """Node id of grid point (i, j, k)."""
        ns, nt, _ = self.shape
        return np.asarray(i) + (ns + 1) * (np.asarray(j) + (nt + 1) * np.asarray(k))


def mapped_block(fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], shape: tuple[int, int, int],
                 name: str = "block", s=None, t=None, r=None) -> Block:
    """Mesh the image of the unit cube under ``fn(S, T, R) -> (..., 3)`` with hexahedra.

    ``s``, ``t``, ``r`` optionally give the grid coordinates in [0, 1] (graded grids); their
    lengths must be shape + 1. Cells are checked: a folded map raises MeshError naming the block.
    """
    ns, nt, nr = (int(v) for v in shape)
    if min(ns, nt, nr) < 1:
        raise MeshError(f"block '{name}': shape = {shape}, but expected three ints >= 1")
    axes = [np.linspace(0.0, 1.0, n + 1) if a is None else np.asarray(a, float) for a, n in ((s, ns), (t, nt), (r, nr))]
    for a, n in zip(axes, (ns, nt, nr)):
        if a.shape != (n + 1,):
            raise MeshError(f"block '{name}': a grid coordinate array has {a.size} values, expected {n + 1}")
    S, T, R = np.meshgrid(*axes, indexing="ij")
    X = np.asarray(fn(S, T, R), float)  # (ns+1, nt+1, nr+1, 3)
    nodes = X.transpose(2, 1, 0, 3).reshape(-1, 3)
    i, j, k = (g.ravel() for g in np.meshgrid(np.arange(ns), np.arange(nt), np.arange(nr), indexing="ij"))
    offsets = _CUBE[:, 0] + (ns + 1) * (_CUBE[:, 1] + (nt + 1) * _CUBE[:, 2])
    cells = (i + (ns + 1) * (j + (nt + 1) * k))[:, None] + offsets[None, :]
    det = hex_jacobian_dets(nodes, cells, HEX_NATURAL)  # (m, 8)
    flipped = False
    if np.all(det < 0):  # a left-handed map: mirror the cells (swap r0 and r1 layers)
        cells = cells[:, [4, 5, 6, 7, 0, 1, 2, 3]]
        det = hex_jacobian_dets(nodes, cells, HEX_NATURAL)
        flipped = True
    bad = np.flatnonzero(det.min(axis=1) <= 0)
    if bad.size:
        raise MeshError(f"block '{name}': {bad.size} folded or inverted cells (first {bad[:5].tolist()}); "
                        "the mapping is not one-to-one at this resolution")
    sides = {}
    for side in _SIDE_FACES:
        axis, end = "str".index(side[0]), int(side[1])
        local = side if not flipped or axis != 2 else f"r{1 - end}"  # mirrored cells swap r0 and r1
        sel = (i, j, k)[axis] == (0 if end == 0 else (ns, nt, nr)[axis] - 1)
        sides[side] = cells[sel][:, _SIDE_FACES[local]]
    return Block(nodes, cells, sides, (ns, nt, nr))


def split_tets(cells: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Six positive tetrahedra per hexahedron (Kuhn split; conforming on a structured grid)."""
    tets = cells[:, _kuhn_tets()].reshape(-1, 4)
    vol = tet_signed_volumes(nodes, tets)
    flip = vol < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    return tets
