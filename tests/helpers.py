"""Small shared helpers for the solver tests."""

import numpy as np

from tiknee.mesh import box_hex, box_tet

GENERATORS = {"tetra": box_tet, "hexahedron": box_hex}


def box(cell_type, shape, size, distort_amplitude=0.0, seed=0):
    """A box mesh of one part 'block', optionally with randomly moved interior nodes."""
    from tiknee.mesh import distort
    mesh = GENERATORS[cell_type](shape, size)
    return distort(mesh, distort_amplitude, seed=seed) if distort_amplitude else mesh


def boundary_nodes(mesh):
    return np.unique(np.concatenate([mesh.node_sets[k] for k in ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")]))


def combine(**parts):
    """One mesh from several single-part box meshes: part names from the keywords; node sets and
    surfaces renamed '<part>_<name>'. Nodes are not merged (separate bodies)."""
    from tiknee.mesh import join_meshes
    return join_meshes({name: (mesh, shift) for name, (mesh, shift) in parts.items()})
