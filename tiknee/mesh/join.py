"""One mesh from several: the parts of separate meshes side by side, their ids offset."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .mesh import ElementBlock, Mesh, MeshError, Surface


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
    nodes, blocks, sets, surfaces, offset = [], {}, {}, {}, 0
    for name, piece in pieces.items():
        mesh, shift = piece if isinstance(piece, tuple) else (piece, (0.0, 0.0, 0.0))
        if not isinstance(mesh, Mesh):
            raise MeshError(f"join_meshes: piece {name!r} is a {type(mesh).__name__}, expected a Mesh or (Mesh, shift)")
        renamed = {p: (name if len(mesh.blocks) == 1 else f"{name}_{p}") for p in mesh.blocks}
        nodes.append(mesh.nodes + np.asarray(shift, dtype=np.float64))
        for part, block in mesh.blocks.items():
            blocks[renamed[part]] = ElementBlock(renamed[part], block.cell_type, block.conn + offset)
        for key, ids in mesh.node_sets.items():
            sets[f"{name}_{key}"] = ids + offset
        for key, s in mesh.surfaces.items():
            surfaces[f"{name}_{key}"] = Surface(f"{name}_{key}", renamed[s.part], s.cell_type, s.facets + offset)
        offset += mesh.n_nodes
    clash = len(blocks) != sum(len(p[0].blocks if isinstance(p, tuple) else p.blocks) for p in pieces.values())
    if clash:
        raise MeshError(f"join_meshes: part names clash after renaming ({sorted(blocks)})")
    return Mesh(np.vstack(nodes), blocks, sets, surfaces)
