"""Tests of tiknee.mesh: checks, generators, surfaces and meshio round trips (no Taichi)."""

from __future__ import annotations

import re
import warnings

import meshio
import numpy as np
import pytest

from tiknee.mesh import (
    FACE_NAMES,
    ElementBlock,
    Mesh,
    MeshError,
    Surface,
    box_hex,
    box_tet,
    distort,
    element_volumes,
    merge_coincident_nodes,
    validate_mesh,
)

SHAPE, SIZE, ORIGIN = (3, 2, 4), (2.0, 3.0, 1.5), (1.0, -1.0, 0.5)
BOX_VOLUME = SIZE[0] * SIZE[1] * SIZE[2]
BOX_AREA = 2 * (SIZE[0] * SIZE[1] + SIZE[1] * SIZE[2] + SIZE[0] * SIZE[2])
GENERATORS = [box_hex, box_tet]


def total_volume(mesh: Mesh) -> float:
    return sum(float(element_volumes(mesh.nodes, b).sum()) for b in mesh.blocks.values())


def with_conn(mesh: Mesh, conn: np.ndarray, part: str = "block") -> Mesh:
    block = mesh.blocks[part]
    return Mesh(mesh.nodes, {part: ElementBlock(part, block.cell_type, conn)})


def two_part_mesh() -> Mesh:
    """A tetra box with a hexahedron lid on separate nodes, plus a lid node set and surface."""
    base = box_tet((2, 2, 2), (1.0, 1.0, 1.0), part="tibia")
    lid = box_hex((2, 1, 1), (1.0, 1.0, 0.5), (0.0, 0.0, 1.5), part="lid")
    off = base.n_nodes
    mesh = Mesh(
        np.vstack([base.nodes, lid.nodes]),
        {"tibia": base.blocks["tibia"], "lid": ElementBlock("lid", "hexahedron", lid.blocks["lid"].conn + off)},
        dict(base.node_sets),
        dict(base.surfaces),
    )
    mesh.add_node_set("lid_top", lid.node_sets["zmax"] + off)
    mesh.add_surface(Surface("lid_top", "lid", "quad", lid.surfaces["zmax"].facets + off))
    return mesh


def assert_same_mesh(a: Mesh, b: Mesh) -> None:
    np.testing.assert_array_equal(a.nodes, b.nodes)
    assert list(a.blocks) == list(b.blocks)
    for part, block in a.blocks.items():
        assert b.blocks[part].cell_type == block.cell_type
        np.testing.assert_array_equal(b.blocks[part].conn, block.conn)
    assert set(a.node_sets) == set(b.node_sets)
    for name, ids in a.node_sets.items():
        np.testing.assert_array_equal(b.node_sets[name], ids)
    assert set(a.surfaces) == set(b.surfaces)
    for name, surf in a.surfaces.items():
        assert (b.surfaces[name].part, b.surfaces[name].cell_type) == (surf.part, surf.cell_type)
        np.testing.assert_array_equal(b.surfaces[name].facets, surf.facets)


# ---------------------------------------------------------------- validation errors


def test_nan_coordinate_names_node_and_part():
    mesh = box_tet((1, 1, 1))
    mesh.nodes[5, 1] = np.nan
    with pytest.raises(MeshError, match=r"non-finite.*node ids \[5\].*'block'"):
        mesh.validate()


def test_connectivity_out_of_range_names_part_element_and_index():
    mesh = box_tet((1, 1, 1))
    conn = mesh.blocks["block"].conn.copy()
    conn[2, 1] = 99
    with pytest.raises(MeshError, match=r"part 'block'.*element ids \[2\].*outside \[0, 8\): \[99\]"):
        with_conn(mesh, conn).validate()


def test_negative_connectivity_is_out_of_range():
    mesh = box_hex((2, 1, 1))
    conn = mesh.blocks["block"].conn.copy()
    conn[1, 7] = -1
    with pytest.raises(MeshError, match=r"part 'block'.*element ids \[1\].*\[-1\]"):
        with_conn(mesh, conn).validate()


def test_repeated_node_is_degenerate():
    mesh = box_tet((1, 1, 1))
    conn = mesh.blocks["block"].conn.copy()
    conn[4, 3] = conn[4, 0]
    with pytest.raises(MeshError, match=r"part 'block'.*degenerate, element ids \[4\].*repeat a node"):
        with_conn(mesh, conn).validate()


def test_inverted_tetra():
    mesh = box_tet((2, 1, 1))
    conn = mesh.blocks["block"].conn.copy()
    conn[3] = conn[3, [0, 2, 1, 3]]
    with pytest.raises(MeshError, match=r"part 'block' \(tetra\): inverted, element ids \[3\]") as err:
        with_conn(mesh, conn).validate()
    assert "signed volume < 0: [-0.0833]" in str(err.value)
    assert "degenerate" not in str(err.value)


def test_inverted_hexahedron():
    mesh = box_hex((3, 1, 1))
    conn = mesh.blocks["block"].conn.copy()
    conn[1] = conn[1, [4, 5, 6, 7, 0, 1, 2, 3]]  # top and bottom swapped: a mirror image
    with pytest.raises(MeshError, match=r"part 'block' \(hexahedron\): inverted, element ids \[1\]") as err:
        with_conn(mesh, conn).validate()
    assert re.search(r"min corner Jacobian det < 0: \[-0\.0\d+\]", str(err.value))


def test_partly_inverted_hexahedron_is_caught_at_a_corner():
    mesh = box_hex((1, 1, 1))
    mesh.nodes[6] = [0.2, 0.2, 0.2]  # corner pushed through the element: volume may stay positive
    with pytest.raises(MeshError, match=r"inverted, element ids \[0\]"):
        mesh.validate()


def test_flat_tetra_is_degenerate():
    mesh = box_tet((1, 1, 1))
    conn = np.vstack([mesh.blocks["block"].conn, [[0, 1, 3, 2]]])  # the four z=0 corners
    with pytest.raises(MeshError, match=r"part 'block' \(tetra\): degenerate, element ids \[6\]"):
        with_conn(mesh, conn).validate()


def test_flat_hexahedron_is_degenerate():
    mesh = box_hex((2, 1, 1))
    top = mesh.blocks["block"].conn[0, 4:]
    mesh.nodes[top, 2] = 0.0  # squash element 0 (and half of element 1) to z = 0
    with pytest.raises(MeshError, match=r"part 'block' \(hexahedron\): degenerate, element ids \[0") as err:
        validate_mesh(mesh)
    assert "inverted" not in str(err.value)


def test_duplicate_nodes_named_as_pairs():
    mesh = box_tet((1, 1, 1))
    nodes = np.vstack([mesh.nodes, mesh.nodes[5]])
    conn = mesh.blocks["block"].conn.copy()
    conn[conn == 5] = 8  # every element now uses the copy, but leave one on the original
    conn[0, conn[0] == 8] = 5
    dup = Mesh(nodes, {"block": ElementBlock("block", "tetra", conn)})
    with pytest.raises(MeshError, match=r"duplicate nodes.*pairs \[\[5, 8\]\].*'block'"):
        dup.validate()
    merged = merge_coincident_nodes(dup, tol=1e-9)
    merged.validate()
    assert merged.n_nodes == 8
    np.testing.assert_array_equal(merged.blocks["block"].conn, mesh.blocks["block"].conn)


def test_unused_node():
    mesh = box_hex((1, 1, 1))
    extra = Mesh(np.vstack([mesh.nodes, [5.0, 5.0, 5.0]]), dict(mesh.blocks))
    with pytest.raises(MeshError, match=r"unused nodes.*node ids \[8\]"):
        extra.validate()


def test_bad_node_set():
    mesh = box_hex((1, 1, 1))
    bad = Mesh(mesh.nodes, dict(mesh.blocks), {"femur_tip": np.array([2, 999])})
    with pytest.raises(MeshError, match=r"node set 'femur_tip'.*node ids \[999\]"):
        bad.validate()
    with pytest.raises(MeshError, match=r"femur_tip.*\[999\]"):
        mesh.add_node_set("femur_tip", [2, 999])


def test_surface_with_unknown_part():
    mesh = box_tet((1, 1, 1))
    mesh.surfaces["ghost"] = Surface("ghost", "femur", "triangle", [[0, 1, 2]])
    with pytest.raises(MeshError, match=r"surface 'ghost'.*part 'femur'"):
        mesh.validate()
    with pytest.raises(MeshError, match=r"'femur'"):
        mesh.add_surface(Surface("ghost2", "femur", "triangle", [[0, 1, 2]]))


def test_errors_list_ten_ids_and_the_count():
    mesh = box_tet((3, 3, 3))
    conn = mesh.blocks["block"].conn[:, [0, 2, 1, 3]]
    with pytest.raises(MeshError, match=r"element ids \[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, \.\.\.\] \(162 in all\)"):
        with_conn(mesh, conn).validate()


def test_constructor_errors_name_field_and_value():
    with pytest.raises(MeshError, match=r"part='femur'.*conn.shape = \(2, 3\).*\(n, 4\)"):
        ElementBlock("femur", "tetra", np.zeros((2, 3), dtype=int))
    with pytest.raises(MeshError, match=r"cell_type = 'tetra10'"):
        ElementBlock("femur", "tetra10", np.zeros((2, 10), dtype=int))
    with pytest.raises(MeshError, match=r"part = 'a:b'"):
        ElementBlock("a:b", "tetra", np.zeros((0, 4), dtype=int))
    with pytest.raises(MeshError, match=r"nodes.shape = \(4, 2\)"):
        Mesh(np.zeros((4, 2)), {})
    block = ElementBlock("femur", "tetra", [[0, 1, 2, 3]])
    with pytest.raises(MeshError, match=r"blocks\['tibia'\].part = 'femur'"):
        Mesh(np.eye(4, 3), {"tibia": block})
    assert not block.conn.flags.writeable


# ---------------------------------------------------------------- generators and surfaces


@pytest.mark.parametrize("gen", GENERATORS)
def test_box_validates_and_fills_the_box(gen):
    mesh = gen(SHAPE, SIZE, ORIGIN)
    mesh.validate()
    n_cells = SHAPE[0] * SHAPE[1] * SHAPE[2]
    assert mesh.n_elements == n_cells * (1 if gen is box_hex else 6)
    assert mesh.n_nodes == (SHAPE[0] + 1) * (SHAPE[1] + 1) * (SHAPE[2] + 1)
    vols = element_volumes(mesh.nodes, mesh.blocks["block"])
    assert (vols > 0).all()
    assert total_volume(mesh) == pytest.approx(BOX_VOLUME, rel=1e-12)
    np.testing.assert_allclose(mesh.nodes.min(axis=0), ORIGIN)
    np.testing.assert_allclose(mesh.nodes.max(axis=0), np.add(ORIGIN, SIZE))


@pytest.mark.parametrize("gen", GENERATORS)
def test_boundary_area_and_node_areas(gen):
    mesh = gen(SHAPE, SIZE, ORIGIN)
    boundary = mesh.boundary_surface("block")
    assert boundary.name == "block_boundary"
    assert boundary.areas(mesh.nodes).sum() == pytest.approx(BOX_AREA, rel=1e-12)
    node_areas = boundary.node_areas(mesh.nodes)
    assert node_areas.shape == boundary.nodes.shape
    assert (node_areas > 0).all()
    assert node_areas.sum() == pytest.approx(BOX_AREA, rel=1e-12)
    faces = sum(mesh.surfaces[name].areas(mesh.nodes).sum() for name in FACE_NAMES)
    assert faces == pytest.approx(BOX_AREA, rel=1e-12)


@pytest.mark.parametrize("gen", GENERATORS)
def test_face_sets_and_surfaces(gen):
    mesh = gen(SHAPE, SIZE, ORIGIN)
    lo, hi = np.array(ORIGIN), np.add(ORIGIN, SIZE)
    for axis in range(3):
        for name, plane in zip(FACE_NAMES[2 * axis : 2 * axis + 2], (lo[axis], hi[axis])):
            ids = mesh.node_sets[name]
            others = [SHAPE[a] + 1 for a in range(3) if a != axis]
            assert ids.size == others[0] * others[1]
            np.testing.assert_allclose(mesh.nodes[ids, axis], plane)
            surf = mesh.surfaces[name]
            np.testing.assert_array_equal(surf.nodes, ids)
            expected = np.zeros(3)
            expected[axis] = -1.0 if name.endswith("min") else 1.0
            np.testing.assert_allclose(surf.normals(mesh.nodes), np.tile(expected, (surf.n_facets, 1)), atol=1e-12)


@pytest.mark.parametrize("gen", GENERATORS)
@pytest.mark.parametrize("keep_boundary", [True, False])
def test_normals_point_outward(gen, keep_boundary):
    mesh = distort(gen(SHAPE, SIZE, ORIGIN), 0.3, seed=3, keep_boundary=keep_boundary)
    boundary = mesh.boundary_surface("block")
    centre = np.add(ORIGIN, np.multiply(SIZE, 0.5))
    out = mesh.nodes[boundary.facets].mean(axis=1) - centre
    assert (np.einsum("fi,fi->f", boundary.normals(mesh.nodes), out) > 0).all()
    np.testing.assert_allclose(np.linalg.norm(boundary.normals(mesh.nodes), axis=1), 1.0)


def test_quad_node_areas_on_a_distorted_quad():
    pts = np.array([[0.0, 0.0, 0.0], [3.0, 0.2, 0.0], [2.5, 2.0, 0.0], [-0.4, 1.4, 0.0]])
    quad = Surface("q", "p", "quad", [[0, 1, 2, 3]])
    x, y = pts[:, 0], pts[:, 1]
    shoelace = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    node_areas = quad.node_areas(pts)
    assert quad.areas(pts)[0] == pytest.approx(shoelace, rel=1e-13)
    assert node_areas.sum() == pytest.approx(shoelace, rel=1e-13)
    # int N_a dA by 8x8 Gauss in the natural square: 2x2 is exact for a planar bilinear quad.
    g, w = np.polynomial.legendre.leggauss(8)
    xi, eta = (a.ravel() for a in np.meshgrid(g, g))
    wts = np.outer(w, w).ravel()
    sx, sy = np.array([-1, 1, 1, -1]), np.array([-1, -1, 1, 1])
    n = 0.25 * (1 + np.outer(xi, sx)) * (1 + np.outer(eta, sy))
    dxi, deta = 0.25 * sx * (1 + np.outer(eta, sy)), 0.25 * sy * (1 + np.outer(xi, sx))
    det = np.abs((dxi @ x) * (deta @ y) - (dxi @ y) * (deta @ x))
    np.testing.assert_allclose(node_areas, (wts * det) @ n, rtol=1e-13)
    assert not np.allclose(node_areas, shoelace / 4)  # a distorted quad is not shared equally

    warped = pts.copy()
    warped[2, 2] = 0.7
    assert quad.node_areas(warped).sum() == pytest.approx(quad.areas(warped).sum(), rel=1e-13)
    assert quad.areas(warped)[0] > shoelace


def test_triangle_node_areas_are_thirds():
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [2.0, 3.0, 1.0]])
    tri = Surface("t", "p", "triangle", [[0, 1, 2], [1, 3, 2]])
    areas = tri.areas(pts)
    assert areas[0] == pytest.approx(3.0)
    np.testing.assert_allclose(tri.node_areas(pts), [areas[0] / 3, areas.sum() / 3, areas.sum() / 3, areas[1] / 3])


def test_subset_by_mask_and_indices():
    mesh = box_hex((2, 2, 2))
    boundary = mesh.boundary_surface("block", name="skin")
    top = boundary.subset(boundary.normals(mesh.nodes)[:, 2] > 0.5, "top")
    assert (top.name, top.part, top.n_facets) == ("top", "block", 4)
    np.testing.assert_array_equal(top.nodes, mesh.node_sets["zmax"])
    assert boundary.subset([0, 2], "two").n_facets == 2
    assert boundary.subset([], "none").n_facets == 0
    with pytest.raises(MeshError, match=r"subset: selection.shape = \(3,\)"):
        boundary.subset(np.ones(3, dtype=bool), "bad")


def test_boundary_surface_of_each_part():
    mesh = two_part_mesh()
    mesh.validate()
    tibia, lid = mesh.boundary_surface("tibia"), mesh.boundary_surface("lid")
    assert tibia.cell_type == "triangle" and lid.cell_type == "quad"
    assert tibia.areas(mesh.nodes).sum() == pytest.approx(6.0)
    assert lid.areas(mesh.nodes).sum() == pytest.approx(2 * (1.0 + 0.5 + 0.5))
    np.testing.assert_array_equal(mesh.part_nodes("lid"), np.arange(27, 27 + 12))
    with pytest.raises(MeshError, match=r"part = 'femur'"):
        mesh.part_nodes("femur")


# ---------------------------------------------------------------- distort


@pytest.mark.parametrize("gen", GENERATORS)
@pytest.mark.parametrize("keep_boundary", [True, False])
def test_distort_keeps_validity_and_volume(gen, keep_boundary):
    mesh = gen((4, 4, 4), (2.0, 2.0, 2.0))
    moved = distort(mesh, 0.3, seed=7, keep_boundary=keep_boundary)
    moved.validate()
    assert total_volume(moved) == pytest.approx(8.0, rel=1e-12)
    shift = np.linalg.norm(moved.nodes - mesh.nodes, axis=1)
    assert shift.max() <= 0.3 * 0.5 + 1e-12
    assert shift.max() > 0.05
    boundary = mesh.boundary_surface("block").nodes
    interior = np.setdiff1d(np.arange(mesh.n_nodes), boundary)
    assert (shift[interior] > 0).mean() > 0.9
    if keep_boundary:
        assert (shift[boundary] == 0).all()
    else:
        assert (shift[boundary] > 0).any()
        np.testing.assert_array_equal(moved.nodes.min(axis=0), mesh.nodes.min(axis=0))
        np.testing.assert_array_equal(moved.nodes.max(axis=0), mesh.nodes.max(axis=0))
        for axis, name in enumerate(("xmin", "ymin", "zmin")):
            assert (moved.nodes[mesh.node_sets[name], axis] == 0.0).all()
        area = moved.boundary_surface("block").areas(moved.nodes).sum()
        assert area == pytest.approx(24.0, rel=1e-12)
    assert set(moved.node_sets) == set(mesh.node_sets) and set(moved.surfaces) == set(mesh.surfaces)
    np.testing.assert_array_equal(distort(mesh, 0.3, seed=7, keep_boundary=keep_boundary).nodes, moved.nodes)


def test_distort_keeps_part_interfaces():
    base = box_tet((2, 2, 2))
    conn = base.blocks["block"].conn
    low = base.nodes[conn].mean(axis=1)[:, 2] < 0.5
    mesh = Mesh(base.nodes, {"a": ElementBlock("a", "tetra", conn[low]), "b": ElementBlock("b", "tetra", conn[~low])})
    moved = distort(mesh, 0.3, seed=1, keep_boundary=False)
    moved.validate()
    mid = np.flatnonzero(np.isclose(base.nodes[:, 2], 0.5))
    np.testing.assert_array_equal(moved.nodes[mid], base.nodes[mid])
    assert total_volume(moved) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("gen", GENERATORS)
def test_distort_backs_off_where_a_large_amplitude_would_invert(gen):
    mesh = gen((5, 5, 5))
    moved = distort(mesh, 2.0, seed=4, keep_boundary=False)
    moved.validate()
    assert total_volume(moved) == pytest.approx(1.0, rel=1e-12)
    assert np.linalg.norm(moved.nodes - mesh.nodes, axis=1).max() > 0.2 * 0.2


def test_distort_rejects_bad_amplitude():
    with pytest.raises(MeshError, match=r"amplitude = -0.1"):
        distort(box_hex(), -0.1)


# ---------------------------------------------------------------- meshio round trips


@pytest.mark.parametrize("encoding", ["sets", "data"])
def test_meshio_round_trip_in_memory(encoding):
    mesh = two_part_mesh()
    m = mesh.to_meshio(encoding)
    assert isinstance(m, meshio.Mesh)
    assert [c.type for c in m.cells] == ["tetra", "hexahedron"] + ["triangle"] * 6 + ["quad"]
    assert_same_mesh(mesh, Mesh.from_meshio(m))


@pytest.mark.parametrize("suffix", [".vtu", ".inp"])
def test_file_round_trip(tmp_path, suffix):
    mesh = two_part_mesh()
    path = tmp_path / f"knee{suffix}"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh.write(path)
        back = Mesh.read(path)
    assert path.stat().st_size > 0
    assert_same_mesh(mesh, back)


def test_vtu_round_trip_of_distorted_hex_keeps_coordinates(tmp_path):
    mesh = distort(box_hex((3, 3, 3)), 0.25, seed=2)
    path = tmp_path / "hex.vtu"
    mesh.write(path)
    assert_same_mesh(mesh, Mesh.read(path))


def test_foreign_file_ignores_lines_and_names_blocks():
    mesh = box_tet((1, 1, 1))
    conn = mesh.blocks["block"].conn
    m = meshio.Mesh(
        mesh.nodes,
        [("vertex", [[0]]), ("line", [[0, 1]]), ("tetra", conn[:3]), ("triangle", [[0, 1, 2]]), ("tetra", conn[3:])],
    )
    with pytest.warns(UserWarning, match=r"ignoring untagged cells of types \['line', 'triangle', 'vertex'\]"):
        back = Mesh.from_meshio(m)
    assert list(back.blocks) == ["block0", "block1"]
    np.testing.assert_array_equal(back.blocks["block1"].conn, conn[3:])


def test_foreign_unsupported_volume_cells_raise():
    m = meshio.Mesh(np.random.default_rng(0).random((10, 3)), [("tetra10", [list(range(10))])])
    with pytest.raises(MeshError, match=r"'tetra10'"):
        Mesh.from_meshio(m)


def test_foreign_abaqus_elsets_become_parts(tmp_path):
    mesh = box_hex((2, 1, 1))
    lines = ["*HEADING", "*NODE"]
    lines += [f"{i + 101}, {x:.17g}, {y:.17g}, {z:.17g}" for i, (x, y, z) in enumerate(mesh.nodes)]
    for eid, row in enumerate(mesh.blocks["block"].conn):
        elset = "FEMUR" if eid == 0 else "TIBIA"
        lines += [f"*ELEMENT, TYPE=C3D8, ELSET={elset}", f"{eid + 1}, " + ", ".join(str(v + 101) for v in row)]
    lines += ["*NSET, NSET=FIXED", "101, 104"]
    path = tmp_path / "foreign.inp"
    path.write_text("\n".join(lines) + "\n")
    back = Mesh.read(path)
    assert sorted(back.blocks) == ["FEMUR", "TIBIA"]
    np.testing.assert_array_equal(back.blocks["TIBIA"].conn, mesh.blocks["block"].conn[1:])
    np.testing.assert_array_equal(back.node_sets["FIXED"], [0, 3])


def test_foreign_gmsh_physical_volumes_become_parts(tmp_path):
    mesh = box_tet((1, 1, 1))
    conn = mesh.blocks["block"].conn
    m = meshio.Mesh(
        mesh.nodes,
        [("line", [[0, 1]]), ("tetra", conn)],
        cell_data={"gmsh:physical": [np.array([1]), np.array([2, 2, 2, 3, 3, 3])],
                   "gmsh:geometrical": [np.array([1]), np.ones(6, dtype=int)]},
        field_data={"axis": np.array([1, 1]), "femur": np.array([2, 3]), "tibia": np.array([3, 3])},
    )
    path = tmp_path / "knee.msh"
    meshio.write(path, m, file_format="gmsh22")
    with pytest.warns(UserWarning, match=r"\['line'\]"):
        back = Mesh.read(path)
    assert sorted(back.blocks) == ["femur", "tibia"]
    np.testing.assert_array_equal(back.blocks["tibia"].conn, conn[3:])


def test_merge_coincident_nodes_of_stacked_boxes():
    low, high = box_hex((2, 2, 1)), box_hex((2, 2, 1), origin=(0.0, 0.0, 1.0), part="top")
    off = low.n_nodes
    mesh = Mesh(
        np.vstack([low.nodes, high.nodes]),
        {"block": low.blocks["block"], "top": ElementBlock("top", "hexahedron", high.blocks["top"].conn + off)},
        {"bottom": low.node_sets["zmin"], "lid": high.node_sets["zmax"] + off},
        {"lid": Surface("lid", "top", "quad", high.surfaces["zmax"].facets + off)},
    )
    with pytest.warns(UserWarning, match=r"9 pairs of coincident nodes belong to different parts"):
        mesh.validate()  # an interface between parts: to tie, contact or merge
    merged = merge_coincident_nodes(mesh, tol=1e-6)
    merged.validate()
    assert merged.n_nodes == 27 and mesh.n_nodes == 36
    np.testing.assert_allclose(merged.nodes[merged.node_sets["lid"], 2], 2.0)
    np.testing.assert_allclose(merged.surfaces["lid"].areas(merged.nodes).sum(), 1.0)
    assert total_volume(merged) == pytest.approx(2.0)
    assert np.isin(merged.blocks["block"].conn, merged.blocks["top"].conn).sum() == 4 * 4


def test_overlapping_part_sets_raise_and_part_sets_picks():
    mesh = box_tet((1, 1, 1))
    conn = mesh.blocks["block"].conn
    m = meshio.Mesh(mesh.nodes, [("tetra", conn)], cell_sets={"ALL": [np.arange(6)], "HALF": [np.arange(3)]})
    with pytest.raises(MeshError, match=r"'ALL' and 'HALF' share cell 0"):
        Mesh.from_meshio(m)
    back = Mesh.from_meshio(m, part_sets=["HALF"])
    assert sorted(back.blocks) == ["HALF", "block0"]
    assert back.blocks["HALF"].n_elements == 3
