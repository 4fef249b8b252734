"""Tied interfaces between non-matching meshes: the patch test (uniform stress across the tie)."""

import numpy as np
import pytest

from helpers import combine
from tiknee.materials import StVenantKirchhoff
from tiknee.mesh import box_hex, box_tet
from tiknee.solver import FixedDofs, LoadStep, Model, Solver, Tie

MAT = StVenantKirchhoff(50.0, 0.3, 1e-9)


def _patch(top_generator, method):
    """Two blocks tied across z = 2 with non-matching meshes, loaded on every outer face by the dead
    traction P(I + A) N of a homogeneous deformation, held only against rigid motion at three nodes
    (at their exact values): the homogeneous field is the solution iff the tie carries the uniform
    stress across. Returns the largest relative displacement error."""
    mesh = combine(bottom=(box_hex((4, 4, 2), (3.0, 3.0, 2.0)), (0, 0, 0)),
                   top=(top_generator((3, 3, 2), (3.0, 3.0, 1.5)), (0, 0, 2.0)))
    A = 1e-3 * np.array([[0.5, 0.2, 0.1], [0.2, -0.3, 0.4], [0.1, 0.4, 1.0]])
    P = MAT.pk1_np(np.eye(3) + A)
    exact = mesh.nodes @ A.T
    # three non-collinear bottom nodes hold the rigid motion (values from the exact field)
    base = mesh.node_sets["bottom_zmin"]
    x = mesh.nodes[base]
    n0, n1, n2 = (base[np.argmin(x[:, 0] + x[:, 1])], base[np.argmax(x[:, 0] - x[:, 1])],
                  base[np.argmax(x[:, 1] - x[:, 0])])
    fixed = [FixedDofs(np.array([n0]), (0, 1, 2)), FixedDofs(np.array([n1]), (1, 2)), FixedDofs(np.array([n2]), (2,))]
    model = Model.from_mesh(mesh, {"bottom": MAT, "top": MAT}, fixed=fixed,
                            ties=[Tie("glue", slave="top_zmin", master="bottom_zmax", method=method)])
    ctrl = model.control()
    for part in ("bottom", "top"):
        for face in ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax"):
            if (part, face) in (("bottom", "zmax"), ("top", "zmin")):
                continue  # the tied interface
            surf = mesh.surfaces[f"{part}_{face}"]
            normal = surf.normals(mesh.nodes)[0]
            ctrl.add_traction(surf, mesh.nodes, P @ normal)
    for node, dofs in ((n0, (0, 1, 2)), (n1, (1, 2)), (n2, (2,))):
        for k in dofs:
            ctrl.prescribe(np.array([node]), k, exact[node, k])
    res = Solver(model).solve_step(LoadStep("patch", ctrl, ramp_steps=100, tol_force=1e-11, tol_disp=1e-11))
    return np.abs(res.u - exact).max() / np.abs(exact).max()


@pytest.mark.parametrize("top_generator", [box_hex, box_tet], ids=["hex-on-hex", "tet-on-hex"])
def test_mortar_tie_of_non_matching_meshes_passes_the_patch_test(top_generator):
    assert _patch(top_generator, "mortar") < 1e-6  # uniform strain and stress on both sides of the tie


@pytest.mark.xfail(strict=True, reason="node-to-surface ties pass forces with T^T, not the consistent "
                   "traction of a non-matching interface (measured 7-11 % error); use the mortar tie")
def test_node_to_surface_tie_fails_the_patch_test():
    assert _patch(box_hex, "node") < 1e-6


def test_tie_errors_name_the_culprit():
    mesh = combine(bottom=(box_hex((1, 1, 1), (1.0, 1.0, 1.0)), (0, 0, 0)),
                   top=(box_hex((1, 1, 1), (1.0, 1.0, 1.0)), (0, 0, 1.5)))
    with pytest.raises(ValueError, match=r"Tie 'glue': slave node \d+ is 0.5 mm from master surface"):
        Model.from_mesh(mesh, {"bottom": MAT, "top": MAT}, ties=[Tie("glue", slave="top_zmin", master="bottom_zmax")])


def test_tie_kinematics_and_load_transfer_are_exact():
    """The mortar tie reproduces any linear field on the slave side, and its transfer T^T keeps the
    total force and moment of the slave forces."""
    mesh = combine(bottom=(box_hex((4, 4, 2), (3.0, 3.0, 2.0)), (0, 0, 0)),
                   top=(box_tet((3, 3, 2), (3.0, 3.0, 1.5)), (0, 0, 2.0)))
    model = Model.from_mesh(mesh, {"bottom": MAT, "top": MAT},
                            ties=[Tie("glue", slave="top_zmin", master="bottom_zmax")])
    t = model.ties
    T = t.T.toarray()
    rng = np.random.default_rng(1)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    u = mesh.nodes @ A.T + b
    assert np.abs(T @ u - u[t.slave]).max() < 1e-12
    f_s = rng.normal(size=(t.n, 3))
    f_m = T.T @ f_s
    x = mesh.nodes
    assert np.allclose(f_m.sum(axis=0), f_s.sum(axis=0), atol=1e-12)
    assert np.allclose(np.cross(x, f_m).sum(axis=0), np.cross(x[t.slave], f_s).sum(axis=0), atol=1e-11)
