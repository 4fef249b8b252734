"""Tied interfaces between non-matching meshes: the patch test (uniform stress across the tie)."""

import numpy as np
import pytest

from helpers import combine
from tiknee.materials import StVenantKirchhoff
from tiknee.mesh import box_hex, box_tet
from tiknee.solver import FixedDofs, LoadStep, Model, Solver, Tie

MAT = StVenantKirchhoff(50.0, 0.3, 1e-9)


@pytest.mark.xfail(strict=True, reason="node-to-surface ties transfer forces with T^T, which is not the "
                   "consistent traction on a non-matching interface (measured 7-11 % error); a dual mortar "
                   "tie is needed (issue 3, open)")
@pytest.mark.parametrize("top_generator", [box_hex, box_tet], ids=["hex-on-hex", "tet-on-hex"])
def test_tied_non_matching_meshes_pass_the_patch_test(top_generator):
    mesh = combine(bottom=(box_hex((4, 4, 2), (3.0, 3.0, 2.0)), (0, 0, 0)),
                   top=(top_generator((3, 3, 2), (3.0, 3.0, 1.5)), (0, 0, 2.0)))
    A = 1e-3 * np.array([[0.5, 0.2, 0.1], [0.2, -0.3, 0.4], [0.1, 0.4, 1.0]])
    outer = np.unique(np.concatenate([mesh.node_sets[f"{p}_{f}"] for p in ("bottom", "top")
                                      for f in ("xmin", "xmax", "ymin", "ymax")] +
                                     [mesh.node_sets["bottom_zmin"], mesh.node_sets["top_zmax"]]))
    interface = np.intersect1d(mesh.node_sets["top_zmin"], outer)
    outer = np.setdiff1d(outer, interface)  # tied slaves on the boundary follow the tie
    model = Model.from_mesh(mesh, {"bottom": MAT, "top": MAT}, fixed=[FixedDofs(outer)],
                            ties=[Tie("glue", slave="top_zmin", master="bottom_zmax")])
    exact = mesh.nodes @ A.T
    ctrl = model.control()
    for k in range(3):
        ctrl.prescribe(outer, k, exact[outer, k])
    res = Solver(model).solve_step(LoadStep("patch", ctrl, ramp_steps=100, tol_force=1e-11, tol_disp=1e-11))
    err = np.abs(res.u - exact).max() / np.abs(exact).max()
    assert err < 1e-6  # uniform strain, hence uniform stress, on both sides of the tie


def test_tie_errors_name_the_culprit():
    mesh = combine(bottom=(box_hex((1, 1, 1), (1.0, 1.0, 1.0)), (0, 0, 0)),
                   top=(box_hex((1, 1, 1), (1.0, 1.0, 1.0)), (0, 0, 1.5)))
    with pytest.raises(ValueError, match=r"Tie 'glue': slave node \d+ is 0.5 mm from master surface"):
        Model.from_mesh(mesh, {"bottom": MAT, "top": MAT}, ties=[Tie("glue", slave="top_zmin", master="bottom_zmax")])


def test_tie_kinematics_and_load_transfer_are_exact():
    """What the node-to-surface tie does get right: it reproduces any linear field on the slave side
    and its transfer T^T keeps the total force and moment of the slave forces."""
    mesh = combine(bottom=(box_hex((4, 4, 2), (3.0, 3.0, 2.0)), (0, 0, 0)),
                   top=(box_tet((3, 3, 2), (3.0, 3.0, 1.5)), (0, 0, 2.0)))
    model = Model.from_mesh(mesh, {"bottom": MAT, "top": MAT}, ties=[Tie("glue", slave="top_zmin", master="bottom_zmax")])
    t = model.ties
    rng = np.random.default_rng(1)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    u = mesh.nodes @ A.T + b
    assert np.abs((t.w[:, :, None] * u[t.tri]).sum(axis=1) - u[t.slave]).max() < 1e-12
    f_s = rng.normal(size=(t.n, 3))
    f_m = np.zeros((mesh.n_nodes, 3))
    np.add.at(f_m, t.tri, t.w[:, :, None] * f_s[:, None, :])
    x = mesh.nodes
    assert np.allclose(f_m.sum(axis=0), f_s.sum(axis=0), atol=1e-12)
    assert np.allclose(np.cross(x, f_m).sum(axis=0), np.cross(x[t.slave], f_s).sum(axis=0), atol=1e-11)
