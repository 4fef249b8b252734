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


def indentation_model(material):
    """A 4 x 4 x 2 mm layer fixed at its base and a rigid 2 x 2 x 1 mm indenter just above it,
    free only to move along z, with one contact pass ('press'): a small model of the user's own
    (no knee) for the run loops' tests."""
    from tiknee.solver import ContactPair, FixedDofs, Model, RigidBody

    mesh = combine(layer=(box_hex((4, 4, 2), (4.0, 4.0, 2.0)), (0, 0, 0)),
                   indenter=(box_hex((2, 2, 1), (2.0, 2.0, 1.0)), (1.0, 1.0, 2.01)))
    return Model.from_mesh(mesh, {"layer": material, "indenter": material}, fixed=[FixedDofs("layer_zmin")],
                           bodies=[RigidBody("indenter", part="indenter", fixed_dofs=(0, 1, 3, 4, 5))],
                           contacts=[ContactPair("press", slave="layer_zmax", master="indenter_zmin")])


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, ended but not reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
