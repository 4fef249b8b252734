"""One mesh from several: the parts of separate meshes side by side, their ids offset.

:class:`Assembly` is the one place where parts' nodes are put together (the parametric knee adds
its parts one by one); :func:`join_meshes` joins whole meshes through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from .mesh import ElementBlock, Mesh, MeshError, Surface


@dataclass
class Assembly:
    """Collects parts (each with its own nodes) into one :class:`~tiknee.mesh.Mesh`: node ids of a
    part's cells, surfaces and node sets are given in the part's own numbering plus the offset
    :meth:`add_part` returns."""

    nodes: list[np.ndarray] = field(default_factory=list)
    blocks: dict[str, ElementBlock] = field(default_factory=dict)
    surfaces: dict[str, Surface] = field(default_factory=dict)
    node_sets: dict[str, np.ndarray] = field(default_factory=dict)
    n: int = 0

    def add_part(self, part: str, nodes: np.ndarray, cells: np.ndarray, cell_type: str = "hexahedron") -> int:
        """Add a part; returns the id offset of its nodes."""
        if part in self.blocks:
            raise MeshError(f"Assembly: part '{part}' added twice")
        off = self.n
        self.nodes.append(np.asarray(nodes, float))
        self.blocks[part] = ElementBlock(part, cell_type, np.asarray(cells) + off)
        self.n += len(nodes)
        return off

    def add_surface(self, name: str, part: str, facets: np.ndarray, offset: int) -> None:
        facets = np.asarray(facets) + offset
        kind = "quad" if facets.shape[1] == 4 else "triangle"
        if name in self.surfaces:  # extend
            old = self.surfaces[name]
            if old.part != part or old.cell_type != kind:
                raise MeshError(f"Assembly: surface '{name}' mixes parts or facet types")
            facets = np.concatenate([old.facets, facets])
        self.surfaces[name] = Surface(name, part, kind, facets)

    def add_node_set(self, name: str, ids: np.ndarray, offset: int = 0) -> None:
        ids = np.asarray(ids, np.int64).ravel() + offset
        if name in self.node_sets:
            ids = np.concatenate([self.node_sets[name], ids])
        self.node_sets[name] = np.unique(ids)

    def mesh(self) -> Mesh:
        return Mesh(np.concatenate(self.nodes), dict(self.blocks), dict(self.node_sets), dict(self.surfaces))


def join_meshes(pieces: Mapping[str, Mesh | tuple[Mesh, tuple[float, float, float]]]) -> Mesh:
    """Join meshes into one, without merging nodes: each stays a separate body.

    Parameters
    ----------
    pieces
        Name -> a mesh, or (mesh, shift in mm). A piece with one part gives a part named after the
        piece; a piece with several gives parts ``<name>_<part>``. Node sets and surfaces become
        ``<name>_<set>``.

    Returns
    -------
    Mesh
        Nodes in the order of the pieces; element, set and surface ids offset accordingly.
    """
    asm = Assembly()
    for name, piece in pieces.items():
        mesh, shift = piece if isinstance(piece, tuple) else (piece, (0.0, 0.0, 0.0))
        if not isinstance(mesh, Mesh):
            raise MeshError(f"join_meshes: piece {name!r} is a {type(mesh).__name__}, expected a Mesh or (Mesh, shift)")
        renamed = {p: (name if len(mesh.blocks) == 1 else f"{name}_{p}") for p in mesh.blocks}
        if any(p in asm.blocks for p in renamed.values()):
            raise MeshError(f"join_meshes: part names clash after renaming ({sorted(asm.blocks)} and "
                            f"{sorted(renamed.values())})")
        offset = asm.n
        asm.nodes.append(mesh.nodes + np.asarray(shift, dtype=np.float64))
        asm.n += mesh.n_nodes
        for part, block in mesh.blocks.items():
            asm.blocks[renamed[part]] = ElementBlock(renamed[part], block.cell_type, block.conn + offset)
        for key, ids in mesh.node_sets.items():
            asm.node_sets[f"{name}_{key}"] = ids + offset
        for key, sf in mesh.surfaces.items():
            asm.surfaces[f"{name}_{key}"] = Surface(f"{name}_{key}", renamed[sf.part], sf.cell_type, sf.facets + offset)
    return asm.mesh()
