"""``tiknee export RUN.h5 --vtk DIR``: read back with meshio and pyvista, the displacements are the
run file's bit for bit, the contact pressure, force and gap its per-node values, the part ids
its parts; the .pvd lists every state in moment order."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from helpers import combine
from tiknee.io import RunFile
from tiknee.io.vtk_export import export_vtk
from tiknee.materials import NeoHookean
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
