"""Locality renumbering (tiknee.mesh.reorder): same mesh, new numbering, same forces to rounding."""

import numpy as np
import pytest

from helpers import box
from tiknee.materials import NeoHookean, TransverselyIsotropic
from tiknee.mesh import ElementBlock, Mesh, Surface, locality_order, median_node_span, morton_codes
from tiknee.solver import Model


def shuffled(mesh: Mesh, seed: int = 0) -> Mesh:
    """The same mesh with randomly permuted node and element ids (a worst case for locality)."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(mesh.n_nodes)  # new id -> old id
    new_id = np.empty_like(perm)
    new_id[perm] = np.arange(perm.size)
    blocks = {p: ElementBlock(p, b.cell_type, new_id[b.conn][rng.permutation(b.n_elements)])
              for p, b in mesh.blocks.items()}
    surfaces = {n: Surface(n, s.part, s.cell_type, new_id[s.facets]) for n, s in mesh.surfaces.items()}
    return Mesh(mesh.nodes[perm], blocks, {n: new_id[v] for n, v in mesh.node_sets.items()}, surfaces)


@pytest.mark.parametrize("cell_type", ["tetra", "hexahedron"])
def test_renumbering_keeps_every_element_set_and_surface(cell_type):
    mesh = shuffled(box(cell_type, (12, 10, 14), (3.0, 2.0, 4.0), distort_amplitude=0.2))
    ren = locality_order(mesh)
    new = ren.mesh
    new.validate()
    assert np.array_equal(new.nodes, mesh.nodes[ren.node_order])
    assert np.array_equal(ren.node_order[ren.node_new_id], np.arange(mesh.n_nodes))
    for part, block in mesh.blocks.items():
        order = ren.element_order[part]
        assert np.array_equal(np.sort(order), np.arange(block.n_elements))
        # element e of the new mesh is old element order[e], node for node, in the same vertex order
        assert np.array_equal(ren.node_order[new.blocks[part].conn], block.conn[order])
    for name, surf in mesh.surfaces.items():
        assert np.array_equal(ren.node_order[new.surfaces[name].facets], surf.facets)
    for name, ids in mesh.node_sets.items():
        assert np.array_equal(np.sort(ren.node_order[new.node_sets[name]]), np.sort(ids))
    # locality: a shuffled numbering spans most of the mesh, the renumbered one a small part of it
    assert median_node_span(mesh) > 0.3 * mesh.n_nodes
    assert median_node_span(new) < 0.05 * mesh.n_nodes


def test_morton_codes_follow_the_z_curve():
    # the eight corners of a unit cube: code = x + 2 y + 4 z with each coordinate's top bit
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    assert np.array_equal(morton_codes(corners, bits=1), np.arange(8))
    # two levels on a 4 x 4 x 4 grid (integer coordinates 0..3 quantise to themselves): the lower
    # bit of each coordinate is interleaved first, the upper one three bits up
    pts = np.array([[1, 0, 0], [1, 1, 1], [2, 0, 0], [0, 2, 0], [0, 0, 2], [3, 3, 3], [3, 0, 1]], float)
    assert morton_codes(pts, bits=2).tolist() == [1, 7, 8, 16, 32, 63, 1 + 4 + 8]


@pytest.mark.parametrize("cell_type", ["tetra", "hexahedron"])
def test_renumbered_model_gives_the_same_forces(cell_type):
    """Internal forces of a finite deformation on the original and on the renumbered mesh, with the
    per-element fibre axes carried by ``element_order``: equal to rounding. Tolerance 1e-12 of the
    largest force: the gather sums the same terms in another order (about 20 terms of similar size
    in float64, so a few 1e-16 each); a wrong element or fibre map gives differences of order 1."""
    mesh = box(cell_type, (4, 3, 5), (3.0, 2.0, 4.0), distort_amplitude=0.2, seed=1)
    rng = np.random.default_rng(2)
    n_elem = mesh.blocks["block"].n_elements
    fibre = rng.normal(size=(n_elem, 3))
    u = 0.05 * rng.normal(size=(mesh.n_nodes, 3))
    ren = locality_order(mesh)
    order = ren.element_order["block"]
    for mat in (NeoHookean(10.0, 0.45, 1e-9), TransverselyIsotropic(density=1e-9)):
        kw = {"fibres": {"block": fibre}} if mat.needs_fibre else {}
        kw_new = {"fibres": {"block": fibre[order]}} if mat.needs_fibre else {}
        f = Model.from_mesh(mesh, {"block": mat}, **kw).internal_force_np(u)
        f_new = Model.from_mesh(ren.mesh, {"block": mat}, **kw_new).internal_force_np(u[ren.node_order])
        scale = np.abs(f).max()
        assert scale > 0
        assert np.abs(f_new - f[ren.node_order]).max() <= 1e-12 * scale
