"""``tiknee export RUN.h5 --vtk DIR``: read back with meshio and pyvista, the displacements are the
run file's bit for bit, the contact pressure, force and gap its per-node values, the part ids
its parts, the stresses its element stresses; the .pvd lists every state in moment order. On a
uniaxially pulled fibre-reinforced block the exported von Mises, largest principal and fibre
stresses are the closed form F / a."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from helpers import combine
from tiknee.io import RunFile
from tiknee.io.vtk_export import export_vtk
from tiknee.io.vtk_export import max_principal, von_mises
from tiknee.materials import NeoHookean, TransverselyIsotropic
from tiknee.mesh import box_hex
from tiknee.runner import StateSpec, open_run, run_states, state_datasets
from tiknee.solver import ContactPair, FixedDofs, LoadStep, Model, RigidBody, Solver

MAT = NeoHookean(E=10.0, nu=0.3, density=1e-9)


def _run(path):
    mesh = combine(layer=(box_hex((4, 4, 2), (4.0, 4.0, 2.0)), (0, 0, 0)),
                   indenter=(box_hex((2, 2, 1), (2.0, 2.0, 1.0)), (1.0, 1.0, 2.01)))
    model = Model.from_mesh(mesh, {"layer": MAT, "indenter": MAT}, fixed=[FixedDofs("layer_zmin")],
                            bodies=[RigidBody("indenter", part="indenter", fixed_dofs=(0, 1, 3, 4, 5))],
                            contacts=[ContactPair("press", slave="layer_zmax", master="indenter_zmin")])
    loads = (4.0, 2.0)

    def step(f):
        return lambda: LoadStep(f"{f:g} N", model.control().set_body_load("indenter", force=(0.0, 0.0, -f)),
                                tol_force=1e-5, ramp_steps=100)
    specs = [StateSpec(f"{f:g} N", i - 1, step(f), {"moment_Nm": -float(i)}) for i, f in enumerate(loads)]
    with open_run(path, model, scenario_name="indent", scenario={}, planned_states=2) as writer:
        run_states(Solver(model), writer, specs, lambda i, res, solver: state_datasets(res))
    return path


def test_the_export_reads_back_as_the_run_file(tmp_path):
    import meshio
    import pyvista as pv

    path = _run(tmp_path / "run.h5")
    done = export_vtk(path, tmp_path / "vtk")
    assert sorted(done["parts"]) == ["indenter", "layer"] and len(done["states"]) == 2
    with RunFile(path) as run:
        slaves = run.contact_passes["press"]["slave_nodes"]
        for i, vtu in enumerate(done["states"]):
            state = run.state(i)
            m = meshio.read(vtu)
            assert np.array_equal(m.points, run.nodes)
            assert np.array_equal(m.point_data["displacement"], state["u"])  # bit for bit
            c = state["contact"]["press"]
            assert np.array_equal(m.point_data["contact_pressure"][slaves], c["pressure"])
            assert np.array_equal(m.point_data["contact_normal_force"][slaves], c["fn"])
            assert np.array_equal(m.point_data["contact_gap"][slaves], c["gap"])
            ids = np.concatenate(m.cell_data["part_id"])  # meshio merges blocks of one cell type
            layer = ids == done["parts"].index("layer")
            cells = {k: np.concatenate(m.cell_data[k]) for k in ("stress", "energy_density", "von_mises")}
            sv = state["elements"]["layer"]["stress"]  # Voigt xx, yy, zz, yz, xz, xy; VTK's order: xy, yz, xz
            assert np.array_equal(cells["stress"][layer], sv[:, [0, 1, 2, 5, 3, 4]])
            assert np.array_equal(cells["energy_density"][layer], state["elements"]["layer"]["energy_density"])
            assert cells["von_mises"][layer].max() > 0
            assert not cells["von_mises"][~layer].any()  # the indenter is rigid
            away = np.setdiff1d(np.arange(run.nodes.shape[0]), slaves)
            assert not m.point_data["contact_pressure"][away].any()
            assert np.asarray(c["pressure"]).max() > 0  # the indenter presses
            ids = np.concatenate(m.cell_data["part_id"])
            assert np.array_equal(np.bincount(ids), [len(run.parts[p][1]) for p in done["parts"]])
            grid = pv.read(vtu)  # what ParaView's reader sees
            assert grid.n_cells == sum(len(cells) for _, cells in run.parts.values())
            assert np.array_equal(np.asarray(grid.point_data["displacement"]), state["u"])
    collection = ET.parse(done["pvd"]).getroot().find("Collection")
    steps = [(float(d.get("timestep")), d.get("file")) for d in collection]
    assert steps == [(-1.0, "state_0001.vtu"), (0.0, "state_0000.vtu")]  # played in moment order
    assert all((tmp_path / "vtk" / f).exists() for _, f in steps)


def test_von_mises_and_principal_of_known_tensors():
    s = np.array([[2.0, 0, 0, 0, 0, 0], [1.0, 1.0, 1.0, 0, 0, 0], [0, 0, 0, 0, 0, 3.0], [1.0, -1.0, 0, 0, 0, 0]])
    np.testing.assert_allclose(von_mises(s), [2.0, 0.0, 3.0 * np.sqrt(3.0), np.sqrt(3.0)], atol=1e-14)
    np.testing.assert_allclose(max_principal(s), [2.0, 1.0, 3.0, 1.0], atol=1e-14)


def test_uniaxial_fibre_block_exports_the_closed_form_stress(tmp_path):
    """A 2 x 2 x 4 mm transversely isotropic block, fibres along z, on rollers at z = 0 and pulled
    by a dead 1.2 N on its top: sigma_zz = F / a (a the deformed top area), the only nonzero
    component, so von Mises = largest principal = fibre stress = F / a."""
    import meshio

    mesh = box_hex((2, 2, 4), (2.0, 2.0, 4.0), part="block")
    corner = np.flatnonzero(np.all(mesh.nodes == 0.0, axis=1))
    edge = np.flatnonzero((mesh.nodes[:, 0] == 0.0) & (mesh.nodes[:, 2] == 0.0))
    fibre = np.tile([0.0, 0.0, 1.0], (mesh.blocks["block"].n_elements, 1))
    model = Model.from_mesh(mesh, {"block": TransverselyIsotropic(density=1e-9)}, fibres={"block": fibre},
                            fixed=[FixedDofs("zmin", (2,)), FixedDofs(corner, (0, 1)), FixedDofs(edge, (0,))])
    force = 1.2
    spec = StateSpec("pull", -1, lambda: LoadStep("pull", model.control().add_traction(
        mesh.surfaces["zmax"], mesh.nodes, np.array([0.0, 0.0, force / 4.0])), tol_force=1e-8, tol_disp=1e-10,
        ramp_steps=50), {})
    path = tmp_path / "pull.h5"
    with open_run(path, model, scenario_name="pull", scenario={}, planned_states=1) as writer:
        run_states(Solver(model), writer, [spec], lambda i, res, solver: state_datasets(res))
    done = export_vtk(path, tmp_path / "vtk")
    m = meshio.read(done["states"][0])
    with RunFile(path) as run:
        u = run.state(0)["u"]
    top = mesh.node_sets["zmax"]
    x = mesh.nodes[top] + u[top]
    sigma = force / (np.ptp(x[:, 0]) * np.ptp(x[:, 1]))
    for name in ("von_mises", "max_principal", "fibre_stress"):
        np.testing.assert_allclose(np.concatenate(m.cell_data[name]), sigma, rtol=1e-6, err_msg=name)
    assert sigma > force / 4.0  # the block has narrowed
