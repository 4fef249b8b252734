"""Meshes in: an Abaqus .inp of a two-part model with node sets, element sets and element-based
surfaces, written as a user's mesher writes one (labels not from 1, C3D8R and C3D8 blocks,
``*SURFACE`` by element set and by label), and a Gmsh .msh with physical volumes and surfaces
(facets in the mesher's orientation), each read, solved end to end (contact between the parts, a
load, a run file, the ParaView export) and checked; bad files get one error each that names the
file, the part or surface and the ids."""

from __future__ import annotations

import meshio
import numpy as np
import pytest

from tiknee.io import RunFile
from tiknee.io.vtk_export import export_vtk
from tiknee.materials import NeoHookean
from tiknee.mesh import Mesh, MeshError, box_hex
from tiknee.runner import StateSpec, open_run, run_states, state_datasets
from tiknee.solver import ContactPair, FixedDofs, LoadStep, Model, RigidBody, Solver

LOAD = 6.0  # N on the indenter
CARTILAGE = NeoHookean(E=10.0, nu=0.3, density=1e-9)


def _two_blocks():
    layer = box_hex((4, 4, 2), (4.0, 4.0, 2.0))
    indenter = box_hex((2, 2, 1), (2.0, 2.0, 1.0), origin=(1.0, 1.0, 2.01))
    return layer, indenter


def _inp(path, *, element_type="C3D8R", flip=None, surface_lines=None, extra=(), split=False, tail=()):
    """The two blocks as a flat Abaqus input file: node labels from 1001, element labels from 101
    (layer) and 201 (indenter), an NSET of the layer's base, ELSETs, element-based surfaces."""
    layer, indenter = _two_blocks()
    nodes = np.vstack([layer.nodes, indenter.nodes])
    off = layer.n_nodes
    lc, ic = layer.blocks["block"].conn, indenter.blocks["block"].conn + off
    if flip is not None:
        lc = lc.copy()
        lc[flip] = lc[flip][:, [4, 5, 6, 7, 0, 1, 2, 3]]  # a mirrored (inverted) element
    out = ["*HEADING", "two blocks", "** written by hand, as a mesher writes it", "*NODE"]
    out += [f"{1001 + i}, {x:.6f}, {y:.6f}, {z:.6f}" for i, (x, y, z) in enumerate(nodes)]
    rows = [f"{101 + e}, " + ", ".join(str(1001 + n) for n in row) for e, row in enumerate(lc)]
    if split:  # one part over two blocks of two hexahedron types, as meshers write reduced and full
        out += ["*ELEMENT, TYPE=C3D8R, ELSET=CARTILAGE"] + rows[:5] + ["*Element, type=C3D8, elset=CARTILAGE"]
        out += rows[5:]
    else:
        out += [f"*ELEMENT, TYPE={element_type}, ELSET=CARTILAGE"] + rows
    out.append("*ELEMENT, TYPE=C3D8, ELSET=INDENTER")
    out += [f"{201 + e}, " + ", ".join(str(1001 + n) for n in row) for e, row in enumerate(ic)]
    out += list(extra)
    base = layer.node_sets["zmin"]
    out.append("*NSET, NSET=BASE")
    out += [", ".join(str(1001 + n) for n in base[k:k + 8]) for k in range(0, len(base), 8)]
    top_cells = np.flatnonzero(np.isclose(layer.nodes[lc[:, 4:]].mean(axis=1)[:, 2], 2.0))
    out.append("*ELSET, ELSET=CART_TOP_EL")
    out += [", ".join(str(101 + e) for e in top_cells[k:k + 8]) for k in range(0, len(top_cells), 8)]
    out += ["*SURFACE, NAME=CART_TOP, TYPE=ELEMENT", "CART_TOP_EL, S2"]
    out += surface_lines if surface_lines is not None else (
        ["*SURFACE, NAME=IND_BOTTOM"] + [f"{201 + e}, S1" for e in range(len(ic))])
    out += list(tail)
    path.write_text("\n".join(out) + "\n")
    return path


def _msh(path):
    """The two blocks as Gmsh 2.2: physical volumes CARTILAGE, INDENTER; physical surfaces
    CART_TOP (every other facet reversed, as meshers leave them) and IND_BOTTOM; BASE as a
    physical surface too (its nodes are the support)."""
    layer, indenter = _two_blocks()
    off = layer.n_nodes
    top = layer.surfaces["zmax"].facets.copy()
    top[::2] = top[::2, ::-1]
    cells = [("quad", top), ("quad", indenter.surfaces["zmin"].facets + off), ("quad", layer.surfaces["zmin"].facets),
             ("hexahedron", layer.blocks["block"].conn), ("hexahedron", indenter.blocks["block"].conn + off)]
    tags = [3, 4, 5, 1, 2]
    m = meshio.Mesh(np.vstack([layer.nodes, indenter.nodes]), cells,
                    cell_data={"gmsh:physical": [np.full(len(c), t) for (_, c), t in zip(cells, tags)],
                               "gmsh:geometrical": [np.full(len(c), t) for (_, c), t in zip(cells, tags)]},
                    field_data={"CARTILAGE": np.array([1, 3]), "INDENTER": np.array([2, 3]),
                                "CART_TOP": np.array([3, 2]), "IND_BOTTOM": np.array([4, 2]),
                                "BASE": np.array([5, 2])})
    meshio.write(path, m, file_format="gmsh22", binary=False)
    return path


def _solve(mesh: Mesh, base_nodes, tmp_path):
    model = Model.from_mesh(mesh, {"CARTILAGE": CARTILAGE, "INDENTER": CARTILAGE},
                            fixed=[FixedDofs(base_nodes)],
                            bodies=[RigidBody("indenter", part="INDENTER", fixed_dofs=(0, 1, 3, 4, 5))],
                            contacts=[ContactPair("press", slave="CART_TOP", master="IND_BOTTOM")])
    spec = StateSpec("press", -1, lambda: LoadStep("press", model.control().set_body_load(
        "indenter", force=(0.0, 0.0, -LOAD)), tol_force=1e-5, ramp_steps=100), {})
    path = tmp_path / "run.h5"
    with open_run(path, model, scenario_name="import", scenario={}, planned_states=1) as writer:
        run_states(Solver(model), writer, [spec], lambda i, res, solver: state_datasets(res))
    done = export_vtk(path, tmp_path / "vtk")
    with RunFile(path) as run:
        state = run.state(0)
    return state, done


def _check_solution(state, done):
    c = state["contact"]["press"]
    assert np.sum(c["fn"]) == pytest.approx(LOAD, rel=1e-4)  # the contact carries the load
    assert np.max(c["pressure"]) > 0
    vtu = meshio.read(done["states"][0])
    assert sorted(done["parts"]) == ["CARTILAGE", "INDENTER"]
    assert np.array_equal(vtu.point_data["displacement"], state["u"])
    assert np.concatenate(vtu.cell_data["von_mises"]).max() > 0


def test_abaqus_file_reads_with_its_surfaces_and_solves(tmp_path):
    path = _inp(tmp_path / "blocks.inp")
    mesh = Mesh.read(path)
    layer, indenter = _two_blocks()
    assert sorted(mesh.blocks) == ["CARTILAGE", "INDENTER"]
    np.testing.assert_array_equal(mesh.blocks["CARTILAGE"].conn, layer.blocks["block"].conn)
    top = mesh.surfaces["CART_TOP"]
    assert top.part == "CARTILAGE" and top.n_facets == 16
    # outward: the top's normals point up, the indenter's bottom's down
    assert np.allclose(top.normals(mesh.nodes)[..., 2], 1.0)
    assert np.allclose(mesh.surfaces["IND_BOTTOM"].normals(mesh.nodes)[..., 2], -1.0)
    assert np.array_equal(np.sort(mesh.node_sets["BASE"]), np.sort(layer.node_sets["zmin"]))
    state, done = _solve(mesh, "BASE", tmp_path)
    _check_solution(state, done)


def test_abaqus_file_with_a_part_over_two_blocks_and_lookalike_keywords(tmp_path):
    """One ELSET over a C3D8R and a C3D8 block; ``*Surface Interaction``, ``*Element Output`` and
    a lower-case set name in a ``*SURFACE`` line, as Abaqus/CAE writes them."""
    tail = ["*Surface Interaction, name=IntProp-1", "1.,", "*Surface Behavior, pressure-overclosure=HARD",
            "*Step, name=Step-1", "*Static", "1., 1., 1e-05, 1.", "*Output, field", "*Element Output, directions=YES",
            "S, E", "*Node Output", "U, RF", "*End Step"]
    path = _inp(tmp_path / "cae.inp", split=True, tail=tail,
                surface_lines=["*Surface, type=ELEMENT, name=IND_BOTTOM", "** the indenter's underside",
                               "ind_el, S1", "*Elset, elset=IND_EL, generate", "201, 204, 1"])
    mesh = Mesh.read(path)
    layer, _ = _two_blocks()
    np.testing.assert_array_equal(mesh.blocks["CARTILAGE"].conn, layer.blocks["block"].conn)
    assert sorted(mesh.blocks) == ["CARTILAGE", "INDENTER"]
    assert mesh.surfaces["IND_BOTTOM"].n_facets == 4 and mesh.surfaces["IND_BOTTOM"].part == "INDENTER"


def test_gmsh_file_reads_with_its_surfaces_outward_and_solves(tmp_path):
    mesh = Mesh.read(_msh(tmp_path / "blocks.msh"))
    assert sorted(mesh.blocks) == ["CARTILAGE", "INDENTER"]
    assert mesh.surfaces["CART_TOP"].part == "CARTILAGE"
    assert np.allclose(mesh.surfaces["CART_TOP"].normals(mesh.nodes)[..., 2], 1.0)  # the reversed ones put right
    state, done = _solve(mesh, mesh.surfaces["BASE"].nodes, tmp_path)
    _check_solution(state, done)


@pytest.mark.parametrize("case, make, culprit", [
    ("missing part", lambda p: (_inp(p), {"part_sets": ["CARTILAGE", "MENISCUS"]}), r"part_sets = \['MENISCUS'\]"),
    ("unknown element type", lambda p: (_inp(p, element_type="C3D8T"), {}), "C3D8T"),
    ("unsupported element type", lambda p: (_inp(p, extra=["*ELEMENT, TYPE=C3D6, ELSET=WEDGES",
                                                           "301, 1001, 1002, 1007, 1026, 1027, 1032"]), {}),
     r"cell type 'wedge' \(cell block 2, 1 cells, in sets \['WEDGES'\]\) is not supported"),
    ("inverted elements", lambda p: (_inp(p, flip=[3, 7]), {}),
     r"part 'CARTILAGE' \(hexahedron\): inverted, element ids \[3, 7\]"),
    ("surface naming no elements", lambda p: (_inp(p, surface_lines=["*SURFACE, NAME=IND_BOTTOM"]), {}),
     "surface 'IND_BOTTOM' names no elements"),
    ("surface naming a missing element", lambda p: (_inp(p, surface_lines=["*SURFACE, NAME=IND_BOTTOM", "999, S1"]),
                                                    {}), "surface 'IND_BOTTOM' names element 999"),
    ("surface naming a missing set", lambda p: (_inp(p, surface_lines=["*SURFACE, NAME=IND_BOTTOM", "NOPE, S1"]),
                                                {}), "element set 'NOPE'"),
    ("surface across parts", lambda p: (_inp(p, surface_lines=["*SURFACE, NAME=IND_BOTTOM", "201, S1", "101, S1"]),
                                        {}), r"spans parts \['CARTILAGE', 'INDENTER'\]"),
    ("a face S0", lambda p: (_inp(p, surface_lines=["*SURFACE, NAME=IND_BOTTOM", "201, S0"]), {}),
     "face 'S0'; expected S1..S6"),
])
def test_a_bad_file_gets_one_error_naming_file_and_culprit(tmp_path, case, make, culprit):
    path, kwargs = make(tmp_path / "bad.inp")
    with pytest.raises(MeshError, match=culprit) as err:
        Mesh.read(path, **kwargs)
    message = str(err.value)
    assert message.startswith(str(path)), message  # the file first, then the part or surface and ids
