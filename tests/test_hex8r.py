"""H8R, the uniform-strain hexahedron with stiffness hourglass control: patch test, hourglass
resistance, rigid motions, no volumetric locking, cantilever convergence, time step, determinism."""

import numpy as np
import pytest

import verify_cantilever
from helpers import box, boundary_nodes
from tiknee.materials import LinearElastic, NeoHookean, StVenantKirchhoff, TransverselyIsotropic
from tiknee.mesh import box_hex
from tiknee.solver import FixedDofs, LoadStep, Model, Solver, hex8r
from tiknee.solver.element_group import ElementGroup
from tiknee.solver.types import vec3_array
from tiknee.verify import linear_reference as lr

A = 1e-3 * np.array([[1.0, 0.4, -0.2], [0.3, -0.5, 0.6], [-0.1, 0.2, 0.8]])
H8R = {"block": "h8r"}
MATERIALS = {"svk": StVenantKirchhoff(100.0, 0.3, 1e-9), "neo-hooke": NeoHookean(10.0, 0.45, 1e-9),
             "linear": LinearElastic(50.0, 0.3, 1e-9), "trans-iso": TransverselyIsotropic(1e-9)}


def _fibres(mesh, mat):
    if not mat.needs_fibre:
        return None
    # one oblique axis in every element: a uniform material, so the patch test applies
    return {"block": np.tile([0.6, 0.0, 0.8], (mesh.n_elements, 1))}


def _one_element(seed=0, amplitude=0.15):
    """A single free hexahedron, its corners moved randomly (not a parallelepiped)."""
    mesh = box_hex((1, 1, 1), (1.0, 1.5, 2.0))
    rng = np.random.default_rng(seed)
    mesh.nodes[:] = mesh.nodes + amplitude * rng.uniform(-1.0, 1.0, mesh.nodes.shape)
    return mesh


def _stiffness(model, n_dof):
    """Assembled tangent at u = 0, column by column (exact for LinearElastic)."""
    K = np.empty((n_dof, n_dof))
    for j in range(n_dof):
        u = np.zeros(n_dof)
        u[j] = 1e-6
        K[:, j] = model.internal_force_np(u.reshape(-1, 3)).ravel() / 1e-6
    return K


@pytest.mark.parametrize("name", list(MATERIALS))
def test_linear_field_gives_zero_interior_force(name):
    mat = MATERIALS[name]
    mesh = box("hexahedron", (3, 3, 3), (3.0, 2.0, 4.0), distort_amplitude=0.3)
    model = Model.from_mesh(mesh, {"block": mat}, fibres=_fibres(mesh, mat), formulations=H8R)
    assert model.group("block").formulation == "h8r"
    interior = np.setdiff1d(np.arange(mesh.n_nodes), boundary_nodes(mesh))
    for scale in (1.0, 100.0):  # small and finite (10 %) homogeneous strain
        u = mesh.nodes @ (scale * A).T
        f = model.internal_force_np(u)
        f_scale = np.abs(f).max()
        assert f_scale > 0.0
        assert np.abs(f[interior]).max() <= 1e-10 * f_scale
        assert np.abs(f.sum(axis=0)).max() <= 1e-10 * f_scale
        # F = I + A in every element: the (centre) Jacobian is det(I + A) everywhere
        g = model.group("block")
        scratch = g.new_scratch()
        g.energies(vec3_array(u), scratch)
        assert np.allclose(scratch[1].to_numpy(), np.linalg.det(np.eye(3) + scale * A), rtol=1e-12, atol=0)


def test_relaxed_patch_reproduces_the_field_with_hourglass_control():
    mesh = box("hexahedron", (3, 3, 3), (3.0, 2.0, 4.0), distort_amplitude=0.3, seed=3)
    bnd = boundary_nodes(mesh)
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(100.0, 0.3, 1e-9)}, fixed=[FixedDofs(bnd)],
                            formulations=H8R)
    exact = mesh.nodes @ A.T
    ctrl = model.control()
    for k in range(3):
        ctrl.prescribe(bnd, k, exact[bnd, k])
    results = [Solver(model).solve_step(LoadStep("patch", ctrl, ramp_steps=50, tol_force=1e-11, tol_disp=1e-11))
               for _ in range(2)]
    err = np.abs(results[0].u - exact).max() / np.abs(exact).max()
    assert err < 1e-8
    assert np.array_equal(results[0].u, results[1].u)  # identical run to run


def test_hourglass_modes_are_resisted_and_rigid_motions_are_free():
    mesh = _one_element()
    X, loc = mesh.nodes, mesh.blocks["block"].conn[0]  # loc: mesh node of each element node
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(100.0, 0.3, 1e-9)}, formulations=H8R)
    g = model.group("block")
    eps = 1e-3
    f_ref = None
    for alpha in range(4):
        for j in range(3):
            u = np.zeros((8, 3))
            u[loc, j] = eps * hex8r.HOURGLASS[alpha]
            f = model.internal_force_np(u)
            w = float(g.energies(vec3_array(u))[0])
            assert np.abs(f).max() > 0.0 and w > 0.0
            # nearly linear at this size: the work of the force equals twice the energy
            assert np.sum(f * u) == pytest.approx(2.0 * w, rel=1e-2)
            f_ref = max(f_ref or 0.0, np.abs(f).max())
    # translation and a finite rotation (u = (R - I) X gives F = R): no force, to round-off
    ang = 0.3
    R = np.array([[np.cos(ang), -np.sin(ang), 0.0], [np.sin(ang), np.cos(ang), 0.0], [0.0, 0.0, 1.0]])
    for u in (np.tile([0.1, -0.2, 0.3], (8, 1)), X @ R.T - X):
        assert np.abs(model.internal_force_np(u)).max() < 1e-10 * f_ref
    # an hourglass pattern on the rotated body gives the rotated forces (objective)
    d = np.zeros((8, 3))
    d[loc, 0] = eps * hex8r.HOURGLASS[0]
    f0 = model.internal_force_np(d)
    f_rot = model.internal_force_np((X + d) @ R.T - X)
    assert np.abs(f_rot - f0 @ R.T).max() < 1e-3 * np.abs(f0).max()  # to O(eps) of the law's nonlinearity


@pytest.mark.parametrize("eta,rank", [(0.0, 6), (None, 18)])
def test_stiffness_has_only_rigid_zero_modes_with_hourglass_control(eta, rank):
    # the one-point element alone has rank 6 (24 DOFs - 6 rigid - 12 hourglass modes); with the
    # hourglass stiffness it has rank 18, the 6 rigid motions being the only zero-energy modes
    mesh = _one_element(seed=2)
    mat = LinearElastic(100.0, 0.3, 1e-9)
    g = ElementGroup("block", "hexahedron", mesh.blocks["block"].conn, mesh.nodes, mat, 0,
                     formulation="h8r", hourglass_coefficient=eta)
    model = Model.from_mesh(mesh, {"block": mat}, formulations=H8R)
    model.groups[0] = g
    K = _stiffness(model, 24)
    assert np.abs(K - K.T).max() < 1e-8 * np.abs(K).max()
    ev = np.linalg.eigvalsh(0.5 * (K + K.T))
    tol = 1e-8 * ev.max()
    assert int(np.count_nonzero(ev > tol)) == rank
    assert ev.min() > -tol


def test_kernel_matches_numpy_formula():
    """f_a = V sigma B_a + k sum_alpha gamma_alpha,a (gamma_alpha . u) for the linear law (gamma explicit)."""
    mesh = _one_element(seed=4)
    mat = LinearElastic(100.0, 0.3, 1e-9)
    model = Model.from_mesh(mesh, {"block": mat}, formulations=H8R)
    u = 1e-3 * np.random.default_rng(0).standard_normal((8, 3))  # element node order
    conn = mesh.blocks["block"].conn
    B, V = hex8r.mean_gradients(mesh.nodes, conn)
    gamma = hex8r.hourglass_vectors(mesh.nodes[conn], B)[0]  # (4, 8)
    H = u.T @ B[0]
    sigma = mat.pk1_np(np.eye(3) + H)
    k = hex8r.HOURGLASS_COEFFICIENT * mat.p_wave_modulus() * V[0] * np.sum(B[0] ** 2) / 8.0
    f = V[0] * B[0] @ sigma.T + k * gamma.T @ (gamma @ u)
    u_mesh = np.empty_like(u)
    u_mesh[conn[0]] = u
    assert np.allclose(model.internal_force_np(u_mesh)[conn[0]], f, rtol=0.0, atol=1e-12 * np.abs(f).max())
    # gamma is orthogonal to constants and to the coordinates
    assert np.abs(gamma @ np.column_stack([np.ones(8), mesh.nodes[conn[0]]])).max() < 1e-12


def test_mean_gradients_and_lumped_mass():
    mesh = _one_element(seed=5)
    conn = mesh.blocks["block"].conn
    B, V = hex8r.mean_gradients(mesh.nodes, conn)
    assert np.allclose(np.einsum("eai,eaj->eij", mesh.nodes[conn], B), np.eye(3), atol=1e-13)
    assert np.abs(B.sum(axis=1)).max() < 1e-13
    ref = hex8r.reference_data(mesh.nodes, conn)
    assert ref["node_volume"].sum() == pytest.approx(V[0], rel=1e-13)
    # a parallelepiped: V / 8 per node
    para = box_hex((1, 1, 1), (1.0, 2.0, 3.0))
    para.nodes[:] = para.nodes @ np.array([[1.0, 0.3, 0.1], [0.0, 1.0, 0.2], [0.0, 0.0, 1.0]]).T
    r = hex8r.reference_data(para.nodes, para.blocks["block"].conn)
    assert np.allclose(r["node_volume"], r["vol"][0] / 8.0, rtol=1e-13)
    with pytest.raises(ValueError, match="hourglass coefficient"):
        hex8r.reference_data(para.nodes, para.blocks["block"].conn, coefficient=-1.0)


def test_time_step_is_conservative():
    mesh = box("hexahedron", (3, 2, 2), (3.0, 2.0, 2.0), distort_amplitude=0.25, seed=1)
    mat = LinearElastic(100.0, 0.3, 1e-9)
    model = Model.from_mesh(mesh, {"block": mat}, formulations=H8R)
    K = _stiffness(model, 3 * mesh.n_nodes)
    m = np.repeat(model.node_mass_np, 3)
    omega = np.sqrt(np.linalg.eigvalsh(0.5 * (K + K.T) / np.sqrt(np.outer(m, m))).max())
    dt_elem = model.group("block").ref["length"] / np.sqrt(mat.p_wave_modulus() / mat.density)
    assert dt_elem.min() <= 2.0 / omega  # the element bound alone is conservative
    assert 0.97 * omega <= model.omega_max <= omega * (1 + 1e-9)
    assert model.dt <= 2.0 / omega
    assert "part 'block'" in model.time_step.controlling


def _confined_compression(nu, formulations, eta=None):
    """Top displacement of the bulging block below, and its B-bar reference, mm."""
    # A block on a fixed base (all DOFs) under a uniform pressure on its top: the lateral faces
    # bulge, so the strain is not uniform and a locking element would be far too stiff. Reference:
    # the independent B-bar H8 solution (tiknee.verify.linear_reference) on an 8^3 mesh (within
    # 0.4 % of 16^3). Measured top displacement vs reference, distorted 4^3 H8R mesh:
    # nu 0.45: -1.9 % (eta 0.05); nu 0.49: -7.9 % (eta 0.05), -2.2 % (eta 0.01); B-bar H8 on
    # the same 4^3 mesh: -0.8 % / -1.0 %. The hourglass stiffness scales with the P-wave modulus,
    # which grows like 1 / (1 - 2 nu): at nu = 0.49 eta = 0.05 stiffens the bulging block.
    E, p = 10.0, 1e-3  # MPa; strains ~1e-4
    size = (4.0, 4.0, 4.0)

    def top_mean_uz(mesh, u):
        return u[mesh.node_sets["zmax"], 2].mean()

    fine = box_hex((8, 8, 8), size)
    f = np.zeros((fine.n_nodes, 3))
    s = fine.surfaces["zmax"]
    np.add.at(f, s.nodes, np.outer(s.node_areas(fine.nodes), [0.0, 0.0, -p]))
    K = lr.stiffness_matrix(fine.nodes, [("hexahedron", fine.blocks["block"].conn, lr.isotropic_voigt(E, nu))])
    fixed = fine.node_sets["zmin"]
    ref = top_mean_uz(fine, lr.solve_linear(K, f, (3 * fixed[:, None] + np.arange(3)).ravel()).reshape(-1, 3))

    mesh = box("hexahedron", (4, 4, 4), size, distort_amplitude=0.2, seed=7)
    mat = LinearElastic(E, nu, 1e-9)
    model = Model.from_mesh(mesh, {"block": mat}, fixed=[FixedDofs("zmin")], formulations=formulations)
    if eta is not None:  # a softer hourglass control: the default's time step stays stable
        model.groups[0] = ElementGroup("block", "hexahedron", mesh.blocks["block"].conn, mesh.nodes, mat, 0,
                                       formulation="h8r", hourglass_coefficient=eta)
    ctrl = model.control().add_traction(mesh.surfaces["zmax"], mesh.nodes, np.array([0.0, 0.0, -p]))
    res = Solver(model).solve_step(LoadStep("press", ctrl, ramp_steps=200, tol_force=1e-10, tol_disp=1e-10,
                                            max_steps=400_000))
    return top_mean_uz(mesh, res.u), ref


@pytest.mark.parametrize("nu,eta,tol", [(0.45, None, 0.03), (0.49, None, 0.10), (0.49, 0.01, 0.03)])
def test_no_volumetric_locking_in_confined_compression(nu, eta, tol):
    got, ref = _confined_compression(nu, H8R, eta)
    assert got == pytest.approx(ref, rel=tol), f"H8R {got:.5e} mm vs reference {ref:.5e} mm"


@pytest.mark.parametrize("nu,tol", [(0.45, 0.02), (0.49, 0.02)])
def test_fbar_h8_does_not_lock_either(nu, tol):
    """The same block with the default H8 formulation (F-bar). Measured: -0.78 % (nu 0.45) and
    -0.96 % (nu 0.49) against the 8^3 B-bar reference, as the B-bar H8 on this 4^3 mesh (-0.8 and
    -1.0 %): the gap is the coarse mesh's. A locking element fails the 2 %: linear T4 on the same
    block, 4^3 cells of tetrahedra, measured -7.8 % (nu 0.45) and -19.0 % (nu 0.49)."""
    got, ref = _confined_compression(nu, None)
    assert got == pytest.approx(ref, rel=tol), f"H8 F-bar {got:.5e} mm vs reference {ref:.5e} mm"


def _h8r_cantilever(m, L):
    """verify_cantilever's beam, loads and supports, with H8R elements."""
    mesh, base, ctrl = verify_cantilever.build(m, L=L)
    fixed = [FixedDofs(np.flatnonzero(base.node_free_np[:, k] == 0.0), (k,)) for k in range(3)]
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(1000.0, 0.3, 1e-9)}, fixed=fixed, formulations=H8R)
    c = model.control()
    c.node_force[:] = ctrl.node_force
    res = Solver(model).solve_step(LoadStep("tip load", c, ramp_steps=200, tol_force=1e-8, tol_disp=1e-8,
                                            max_steps=1_000_000))
    return float(np.sum(c.node_force * res.u) / 0.01)


@pytest.mark.slow
def test_cantilever_converges_to_timoshenko():
    # measured (eta 0.05): m = 4, 6, 8 -> +2.09 %, +0.93 %, +0.53 % (too flexible, rate ~2);
    # m = 2 is +9.2 %. Bounds: finest error < 1 %, fitted rate >= 1.5.
    L = 5.0
    exact = lr.timoshenko_cantilever_tip_deflection(0.01, L, 1000.0, 0.3, 1.0, 1.0)
    ms = (4, 6, 8)
    errs = [abs(_h8r_cantilever(m, L) - exact) / exact for m in ms]
    rate = np.polyfit(np.log(1.0 / np.array(ms)), np.log(errs), 1)[0]
    assert rate >= 1.5, f"errors {errs}, fitted rate {rate:.2f}"
    assert errs[-1] < 0.01, f"finest-mesh error {errs[-1]:.3%}"


def test_forces_identical_run_to_run():
    mesh = box("hexahedron", (4, 4, 4), (4.0, 4.0, 4.0), distort_amplitude=0.3, seed=2)
    model = Model.from_mesh(mesh, {"block": NeoHookean(10.0, 0.45, 1e-9)}, formulations=H8R)
    u = 1e-2 * np.random.default_rng(3).standard_normal((mesh.n_nodes, 3))
    runs = [model.internal_force_np(u).tobytes() for _ in range(5)]
    assert all(r == runs[0] for r in runs)
    # one set of buffers, whose product arrays are kept between calls: another field between
    # two of u's leaves nothing behind, and an answer is not changed by later calls
    from tiknee.solver.state import ForceBuffers

    buf = ForceBuffers(model)
    first = model.internal_force_np(u, buf)
    kept = buf.product
    model.internal_force_np(-2.0 * u, buf)
    assert buf.product is kept
    assert model.internal_force_np(u, buf).tobytes() == runs[0] == first.tobytes()


def test_formulation_errors():
    hexes = box("hexahedron", (1, 1, 1), (1.0, 1.0, 1.0))
    tets = box("tetra", (1, 1, 1), (1.0, 1.0, 1.0))
    mat = StVenantKirchhoff(100.0, 0.3, 1e-9)
    with pytest.raises(ValueError, match=r"part 'block'.*'h8x'.*\['h8', 'h8r'\]"):
        Model.from_mesh(hexes, {"block": mat}, formulations={"block": "h8x"})
    with pytest.raises(ValueError, match=r"part 'block'.*'h8r'.*tetra"):
        Model.from_mesh(tets, {"block": mat}, formulations={"block": "h8r"})
    with pytest.raises(ValueError, match="nope"):
        Model.from_mesh(hexes, {"block": mat}, formulations={"nope": "h8r"})
    assert Model.from_mesh(hexes, {"block": mat}, formulations={"block": "h8"}).group("block").formulation == "h8"
