"""Element stresses (``ElementGroup.stresses``, ``StepResult.elements``): under a homogeneous
deformation every formulation's stress is the Cauchy stress of the material's NumPy twin,
sigma = P F^T / J, to round-off; under a uniaxial load the solved block's stress is the applied
force over the deformed area, with the lateral stresses zero."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import box
from tiknee.materials import NeoHookean, TransverselyIsotropic
from tiknee.solver import FixedDofs, LoadStep, Model, Solver
from tiknee.solver.types import vec3_array

F_HOMOGENEOUS = np.array([[1.08, 0.03, -0.02], [0.01, 0.95, 0.04], [0.02, -0.03, 1.02]])
MENISCUS = TransverselyIsotropic(E1=120.0, E2=20.0, G12=57.7, nu12=0.3, nu23=0.2, density=1e-9)


def _voigt(s: np.ndarray) -> np.ndarray:
    return np.stack([s[..., 0, 0], s[..., 1, 1], s[..., 2, 2], s[..., 1, 2], s[..., 0, 2], s[..., 0, 1]], axis=-1)


@pytest.mark.parametrize("cell_type,formulation", [("tetra", None), ("hexahedron", "h8"), ("hexahedron", "h8r")])
@pytest.mark.parametrize("material", [NeoHookean(E=10.0, nu=0.45, density=1e-9), MENISCUS], ids=["neo", "ti"])
def test_homogeneous_deformation_gives_the_laws_cauchy_stress(cell_type, formulation, material):
    mesh = box(cell_type, (2, 2, 2), (2.0, 3.0, 1.0), distort_amplitude=0.15, seed=3)
    n_elem = mesh.blocks["block"].n_elements
    rng = np.random.default_rng(1)
    fibre = rng.normal(size=(n_elem, 3))
    fibre /= np.linalg.norm(fibre, axis=1)[:, None]
    model = Model.from_mesh(mesh, {"block": material}, fibres={"block": fibre} if material.needs_fibre else None,
                            formulations={"block": formulation} if formulation else None)
    u = mesh.nodes @ (F_HOMOGENEOUS - np.eye(3)).T
    out = model.groups[0].stresses(vec3_array(u))
    J = np.linalg.det(F_HOMOGENEOUS)
    a = fibre if material.needs_fibre else np.array([1.0, 0.0, 0.0])
    P = material.pk1_np(np.broadcast_to(F_HOMOGENEOUS, (n_elem, 3, 3)), a)
    sigma = P @ F_HOMOGENEOUS.T / J
    np.testing.assert_allclose(out["stress"], _voigt(sigma), rtol=1e-11, atol=1e-11 * np.abs(sigma).max())
    w = material.energy_np(np.broadcast_to(F_HOMOGENEOUS, (n_elem, 3, 3)), a)
    np.testing.assert_allclose(out["energy_density"], w, rtol=1e-11)
    if material.needs_fibre:
        n = fibre @ F_HOMOGENEOUS.T
        n /= np.linalg.norm(n, axis=1)[:, None]
        np.testing.assert_allclose(out["fibre_stress"], np.einsum("ei,eij,ej->e", n, sigma, n), rtol=1e-10,
                                   atol=1e-11 * np.abs(sigma).max())
    else:
        assert "fibre_stress" not in out


@pytest.mark.parametrize("cell_type", ["tetra", "hexahedron"])
def test_uniaxial_block_stress_is_force_over_deformed_area(cell_type):
    """A 2 x 2 x 4 mm block on rollers at z = 0 (one corner pinned), pulled by 0.8 N on its top:
    a homogeneous uniaxial stress state, sigma_zz = F / a with a the deformed top area; every other
    component is zero. Tolerance: the solve's force tolerance (1e-7 N) over the area, far below."""
    mesh = box(cell_type, (2, 2, 4), (2.0, 2.0, 4.0))
    corner = np.flatnonzero(np.all(mesh.nodes == 0.0, axis=1))
    edge = np.flatnonzero((mesh.nodes[:, 0] == 0.0) & (mesh.nodes[:, 2] == 0.0))
    model = Model.from_mesh(mesh, {"block": NeoHookean(E=10.0, nu=0.3, density=1e-9)},
                            fixed=[FixedDofs("zmin", (2,)), FixedDofs(corner, (0, 1)), FixedDofs(edge, (0,))])
    force = 0.8  # N, a dead traction of force / 4 mm^2 on the reference top
    control = model.control().add_traction(mesh.surfaces["zmax"], mesh.nodes, np.array([0.0, 0.0, force / 4.0]))
    res = Solver(model).solve_step(LoadStep("pull", control, tol_force=1e-7, tol_disp=1e-9, ramp_steps=50))
    top = mesh.node_sets["zmax"]
    x = mesh.nodes[top] + res.u[top]
    area = np.ptp(x[:, 0]) * np.ptp(x[:, 1])
    s = res.elements["block"]["stress"]
    np.testing.assert_allclose(s[:, 2], force / area, rtol=1e-5)
    np.testing.assert_allclose(s[:, [0, 1, 3, 4, 5]], 0.0, atol=1e-5 * force / area)
    assert force / area > 0.19  # the stretch has narrowed the block: a < 4 mm^2
