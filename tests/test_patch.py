"""Patch tests: a uniform-strain field is reproduced exactly by T4 and F-bar H8 on distorted meshes."""

import numpy as np
import pytest

from helpers import box, boundary_nodes
from tiknee.materials import NeoHookean, StVenantKirchhoff
from tiknee.solver import FixedDofs, LoadStep, Model, Solver

A = 1e-3 * np.array([[1.0, 0.4, -0.2], [0.3, -0.5, 0.6], [-0.1, 0.2, 0.8]])


@pytest.mark.parametrize("cell_type", ["tetra", "hexahedron"])
@pytest.mark.parametrize("mat", [StVenantKirchhoff(100.0, 0.3, 1e-9), NeoHookean(10.0, 0.45, 1e-9)],
                         ids=["svk", "neo-hooke"])
def test_linear_field_gives_zero_interior_force(cell_type, mat):
    mesh = box(cell_type, (3, 3, 3), (3.0, 2.0, 4.0), distort_amplitude=0.3)
    model = Model.from_mesh(mesh, {"block": mat})
    for scale in (1.0, 100.0):  # small and finite (10 %) homogeneous strain
        u = mesh.nodes @ (scale * A).T
        f = model.internal_force_np(u)
        interior = np.setdiff1d(np.arange(mesh.n_nodes), boundary_nodes(mesh))
        assert interior.size > 0
        f_scale = np.abs(f).max()
        assert np.abs(f[interior]).max() <= 1e-10 * f_scale
        assert np.abs(f.sum(axis=0)).max() <= 1e-10 * f_scale  # self-equilibrated


@pytest.mark.parametrize("cell_type", ["tetra", "hexahedron"])
def test_relaxed_patch_reproduces_the_field(cell_type):
    mesh = box(cell_type, (3, 3, 3), (3.0, 2.0, 4.0), distort_amplitude=0.3, seed=3)
    bnd = boundary_nodes(mesh)
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(100.0, 0.3, 1e-9)}, fixed=[FixedDofs(bnd)])
    exact = mesh.nodes @ A.T
    ctrl = (model.control().prescribe(bnd, 0, exact[bnd, 0]).prescribe(bnd, 1, exact[bnd, 1])
            .prescribe(bnd, 2, exact[bnd, 2]))
    res = Solver(model).solve_step(LoadStep("patch", ctrl, ramp_steps=50, tol_force=1e-11, tol_disp=1e-11))
    err = np.abs(res.u - exact).max() / np.abs(exact).max()
    assert err < 1e-8
