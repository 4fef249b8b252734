"""Relaxation against independent solutions: a sparse direct linear solve (scipy), beam theory,
the analytic bar frequency, and uniaxial closed forms."""

import numpy as np
import pytest
from scipy.optimize import brentq

import verify_cantilever
from helpers import box
from tiknee.materials import NeoHookean, StVenantKirchhoff, TransverselyIsotropic
from tiknee.solver import FixedDamping, FixedDofs, LoadStep, Model, Solver
from tiknee.verify import linear_reference as lr

E, NU, RHO = 100.0, 0.3, 1e-9


def _block_problem(cell_type):
    mesh = box(cell_type, (4, 3, 3), (8.0, 5.0, 5.0), distort_amplitude=0.2, seed=5)
    traction = np.array([0.002, -0.001, -0.004])  # MPa on zmax: strains ~1e-4
    return mesh, traction


@pytest.mark.parametrize("cell_type", ["tetra", "hexahedron"])
def test_relaxation_equals_sparse_direct_solve_and_mass_scaling_does_not_change_it(cell_type):
    mesh, traction = _block_problem(cell_type)
    fixed = mesh.node_sets["zmin"]
    f = np.zeros((mesh.n_nodes, 3))
    surf = mesh.surfaces["zmax"]
    np.add.at(f, surf.nodes, np.outer(surf.node_areas(mesh.nodes), traction))
    K = lr.stiffness_matrix(mesh.nodes, [(cell_type, mesh.blocks["block"].conn, lr.isotropic_voigt(E, NU))])
    dofs = (3 * fixed[:, None] + np.arange(3)).ravel()
    u_ref = lr.solve_linear(K, f, dofs)

    results = {}
    for label, dt_target in (("unscaled", None), ("scaled", "x5")):
        base = Model.from_mesh(mesh, {"block": StVenantKirchhoff(E, NU, RHO)}, fixed=[FixedDofs("zmin")])
        model = base if dt_target is None else Model.from_mesh(
            mesh, {"block": StVenantKirchhoff(E, NU, RHO)}, fixed=[FixedDofs("zmin")], dt_target=5 * base.dt)
        ctrl = model.control().add_traction(surf, mesh.nodes, traction)
        # two steps: half the load, then all of it from that equilibrium
        half = model.control().add_traction(surf, mesh.nodes, 0.5 * traction)
        solver = Solver(model)
        solver.run([LoadStep("half", half, ramp_steps=100, tol_force=1e-9, tol_disp=1e-9),
                    LoadStep("full", ctrl, ramp_steps=100, tol_force=1e-9, tol_disp=1e-9)])
        results[label] = (model, solver.results[-1])
    u = results["unscaled"][1].u
    err = np.abs(u - u_ref).max() / np.abs(u_ref).max()
    assert err < 5e-3, f"relaxed vs direct solve: {err:.2e}"
    # reactions balance the applied load
    assert np.allclose(results["unscaled"][1].reactions.sum(0), -f.sum(0), rtol=1e-6, atol=1e-9)
    model_s, res_s = results["scaled"]
    assert model_s.dt == pytest.approx(5 * results["unscaled"][0].dt, rel=1e-12)
    assert model_s.time_step.added_mass["block"] > 0
    assert np.abs(res_s.u - u).max() / np.abs(u).max() < 5e-3


def test_a_prestrained_bundle_keeps_its_stable_time_step():
    """A reference strain makes the reference state's forces non-zero; the frequency estimate
    linearises about them. A 5 % prestretch changes the neo-Hookean tangent by O(10 %), so omega
    moves by well under 20 % (estimating from f(u) / |u| instead gave 3.6 times omega on the
    knee). Without a prestrain the bundle is the neo-Hookean solid, omega the same to 1e-9."""
    from tiknee.materials import LigamentBundle

    mesh = box("hexahedron", (4, 2, 2), (8.0, 2.0, 2.0), distort_amplitude=0.1)
    axis = {"block": np.tile([1.0, 0.0, 0.0], (mesh.blocks["block"].n_elements, 1))}
    fixed = [FixedDofs("xmin")]

    def omega(mat, fibres=None):
        return Model.from_mesh(mesh, {"block": mat}, fibres=fibres, fixed=fixed).omega_max

    solid = omega(NeoHookean(40.0, 0.45, RHO))
    assert omega(LigamentBundle(40.0, 0.45, RHO), axis) == pytest.approx(solid, rel=1e-9)
    for e0 in (0.05, -0.05):
        assert 0.8 < omega(LigamentBundle(40.0, 0.45, RHO, prestrain=e0), axis) / solid < 1.2, e0


def test_power_iteration_frequency_matches_eigensolver():
    from scipy.sparse import diags
    from scipy.sparse.linalg import eigsh
    mesh = box("hexahedron", (4, 3, 2), (4.0, 3.0, 2.0), distort_amplitude=0.2)
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(E, NU, RHO)})
    K = lr.stiffness_matrix(mesh.nodes, [("hexahedron", mesh.blocks["block"].conn, lr.isotropic_voigt(E, NU))])
    m = np.repeat(lr.lumped_mass(mesh.nodes, [("hexahedron", mesh.blocks["block"].conn, RHO)]), 3)
    w = diags(1 / np.sqrt(m))
    lam = eigsh(w @ K @ w, k=1, which="LA", return_eigenvectors=False)[0]
    omega = np.sqrt(lam)
    # Lanczos stops at a Ritz residual of 1e-4 of the Ritz value: omega^2 within 1e-4 of the
    # operator's, from below. The operator is the force difference at an amplitude of 1e-4 of the
    # smallest element, one-sided, so a nonlinear law's quadratic term shifts it by a strain of
    # that order, and the quotient of the opposite sign (taken too) by as much the other way:
    # 4e-5 of omega above the small-strain matrix here
    assert (1 - 1e-4) * omega <= model.omega_max <= omega * (1 + 2e-4)
    assert model.dt <= 2.0 / omega


def test_frequency_estimate_on_a_piecewise_linear_model():
    """Ties, two-pass contact, tension-only springs and rigid bodies: the Lanczos estimate against
    the dense eigenvalues of the operator assembled column by column from the same force
    differences, and against the power iteration it replaced (which approaches from below, so
    never above it by more than the estimate's 1e-4 of omega^2)."""
    from test_launch import _model
    from tiknee.solver.state import ForceBuffers
    from tiknee.solver.timestep import max_frequency, power_iteration

    model = _model()
    buf = ForceBuffers(model)
    mass, free, scale = model.node_mass_np, model.node_free_np, model.power_iteration_scale
    apply_k = lambda u: model.constrained_force_np(u, buf)  # noqa: E731
    active = np.flatnonzero(((mass[:, None] > 0) & (free != 0)).ravel())
    w = 1.0 / np.sqrt(np.repeat(mass, 3)[active])
    cols = []
    for j in range(active.size):  # the stretching direction of each DOF: the stiffer branch of a spring
        u = np.zeros(3 * mass.size)
        u[active[j]] = scale
        cols.append(w * apply_k(u.reshape(-1, 3)).ravel()[active] / scale * w[j])
    A = np.array(cols).T
    top = np.sqrt(np.linalg.eigvalsh(0.5 * (A + A.T)).max())
    omega, mode = max_frequency(apply_k, mass, free, scale)
    again, _ = max_frequency(apply_k, mass, free, scale)
    assert omega == again  # seeded: bitwise the same
    assert omega == pytest.approx(top, rel=1e-3)
    assert mode.shape == (mass.size, 3) and np.all(mode[free == 0] == 0.0)
    omega_power, _ = power_iteration(apply_k, mass, free, scale)
    assert omega_power <= omega * (1 + 1e-4)
    # started from the mode of a nearby estimate, the same value
    _, near = max_frequency(apply_k, mass * 1.01, free, scale)
    assert max_frequency(apply_k, mass, free, scale, start=near)[0] == pytest.approx(omega, rel=1e-4)


def test_frequency_estimates_run_blas_on_one_thread_and_give_the_threads_back():
    """Inside both estimates (Lanczos and the power iteration) every BLAS library runs one thread,
    seen from the force product they call; after them, each has its own count back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from test_launch import _model
    from tiknee.solver.state import ForceBuffers
    from tiknee.solver.timestep import max_frequency, power_iteration

    model = _model()
    buf = ForceBuffers(model)
    seen = []

    def blas_threads():
        return {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    def apply_k(u):
        seen.append(blas_threads())
        return model.constrained_force_np(u, buf)

    with threadpool_limits(limits=2, user_api="blas"):  # a multithreaded BLAS outside
        before = blas_threads()
        if 2 not in before.values():
            pytest.skip(f"no BLAS library here runs two threads ({before})")
        args = (model.node_mass_np, model.node_free_np, model.power_iteration_scale)
        max_frequency(apply_k, *args)
        n_lanczos = len(seen)
        power_iteration(apply_k, *args, iterations=3, min_iterations=1)
        after = blas_threads()
    assert n_lanczos > 3 and len(seen) == n_lanczos + 3
    assert all(set(s) == set(before) and set(s.values()) == {1} for s in seen)
    assert after == before


def _counted_estimates(monkeypatch, replace=None):
    """Model._max_frequency wrapped: each call's (omega, node_mass, free, tol) is recorded, and
    ``replace(k, omega)`` (k the call's index) may change the omega the build sees."""
    from tiknee.solver import model as model_module

    calls = []
    original = model_module.Model._max_frequency

    def counted(self, node_mass, free, buffers, start=None, tol=model_module.ESTIMATE_TOL):
        omega, mode = original(self, node_mass, free, buffers, start=start, tol=tol)
        if replace is not None:
            omega = replace(len(calls), omega)
        calls.append((omega, node_mass.copy(), free.copy(), tol))
        return omega, mode

    monkeypatch.setattr(model_module.Model, "_max_frequency", counted)
    return calls


def test_mass_scaling_stops_once_its_target_is_reached_within_the_estimates_resolution(monkeypatch):
    """The bonded layer of scenarios/verify_hertz.py scaled to 6 times its stable step: one
    scaling round reaches the target to within the largest frequency's resolution (5e-5), so the
    build takes two estimates (unscaled, scaled), not more rounds chasing the estimate's scatter,
    and the step is the target's to that resolution and no more than the scaled model's own
    limit. The unscaled estimate, asked to 1e-2 since
    it only sets the target, lies within 1 % below the same estimate to 1e-8 (a Ritz value never
    exceeds the top eigenvalue); the scaled one is asked to 1e-4, and the step used is stable by
    the scaled model's estimate to 1e-8. Without mass scaling the only estimate is asked to 1e-4."""
    import verify_hertz
    from tiknee.solver import model as model_module
    from tiknee.solver.state import ForceBuffers
    from tiknee.solver.timestep import max_frequency

    calls = _counted_estimates(monkeypatch)
    _, model, _ = verify_hertz.build(h_min=0.6, layer=2.0, nu=0.45, law="svk")
    ts = model.time_step
    assert [c[3] for c in calls] == [model_module.TARGET_ESTIMATE_TOL, model_module.ESTIMATE_TOL]
    assert ts.dt == pytest.approx(6.0 * ts.dt_stable, rel=model_module.TARGET_REACHED)
    assert ts.dt <= ts.safety * 2.0 / calls[-1][0] * (1 + 1e-12)
    buf = ForceBuffers(model)
    apply_k = lambda u: model.constrained_force_np(u, buf)  # noqa: E731
    omega0, mass0, free0, _ = calls[0]
    tight0, _ = max_frequency(apply_k, mass0, free0, model.power_iteration_scale, tol=1e-8)
    assert tight0 * (1.0 - 1e-2) <= omega0 <= tight0 * (1.0 + 1e-6)
    tight, _ = max_frequency(apply_k, calls[1][1], calls[1][2], model.power_iteration_scale, tol=1e-8)
    assert ts.dt <= ts.safety * 2.0 / tight * (1.0 + 1e-4)

    calls.clear()
    parts = verify_hertz.setup(h_min=0.6, layer=2.0, nu=0.45, law="svk")
    model_module.Model.from_mesh(parts.pop("mesh"), parts.pop("materials"), **parts)
    assert [c[3] for c in calls] == [model_module.ESTIMATE_TOL]


def test_mass_scaling_goes_on_after_a_round_that_gains_nothing(monkeypatch):
    """The build sees a first scaling round that reaches only 1.2 times the unscaled step of a
    6-times target and a second that gains nothing on it. The calibration compounds from round
    to round, so a later round can still gain (the prestrained 3 mm knee's fourth round did,
    after two that did not): the scaling goes on, and ends where a third round reaches the
    target."""
    import verify_hertz

    def replace(k, omega):
        if k == 0:  # the unscaled model: its own omega
            replace.omega0 = omega
            return omega
        return replace.omega0 / 1.2 if k in (1, 2) else replace.omega0 / 6.0

    calls = _counted_estimates(monkeypatch, replace)
    _, model, _ = verify_hertz.build(h_min=0.6, layer=2.0, nu=0.45, law="svk")
    ts = model.time_step
    assert len(calls) == 4
    assert ts.dt == pytest.approx(6.0 * ts.dt_stable, rel=1e-12)


@pytest.mark.parametrize("omega", [float("nan"), 0.0])
def test_a_scaling_round_without_a_frequency(monkeypatch, omega):
    """A scaled model whose estimate is not finite (forces that are not) stops the build with
    the reason; one that does not vibrate at all (omega 0) takes the target step."""
    import verify_hertz

    calls = _counted_estimates(monkeypatch, lambda k, w: omega if k >= 1 else w)
    if omega != omega:
        with pytest.raises(RuntimeError, match="not finite"):
            verify_hertz.build(h_min=0.6, layer=2.0, nu=0.45, law="svk")
        return
    _, model, _ = verify_hertz.build(h_min=0.6, layer=2.0, nu=0.45, law="svk")
    assert len(calls) == 2
    assert model.time_step.dt == pytest.approx(6.0 * model.time_step.dt_stable, rel=1e-12)


@pytest.mark.slow
def test_cantilever_converges_to_timoshenko():
    # L = 5 mm (shear is 2.4 % of the deflection) and m = 3, 4, 6 elements across: past the
    # pre-asymptotic m = 2, within the suite's time; the finest error bound of 1 % is about 3x the
    # measured 0.33 % and well below the 2.4 % shear term that Euler-Bernoulli would miss.
    exact = lr.timoshenko_cantilever_tip_deflection(0.01, 5.0, 1000.0, 0.3, 1.0, 1.0)
    hs, errs = [], []
    for m in (3, 4, 6):
        d, res, _ = verify_cantilever.deflection(m, L=5.0)
        hs.append(1.0 / m)
        errs.append(abs(d - exact) / exact)
    rate = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert rate >= 1.5, f"errors {errs}, fitted rate {rate:.2f}"
    assert errs[-1] < 0.01, f"finest-mesh error {errs[-1]:.3%}"


def test_undamped_bar_vibration_frequency_and_energy():
    L, n_el = 40.0, 20
    mesh = box("hexahedron", (n_el, 1, 1), (L, 2.0, 2.0))
    mat = StVenantKirchhoff(1000.0, 0.0, 1e-9)
    model = Model.from_mesh(mesh, {"block": mat}, fixed=[FixedDofs("xmin", (0,))])
    solver = Solver(model, FixedDamping(0.0))
    amp = 1e-4 * L
    u0 = np.zeros((mesh.n_nodes, 3))
    u0[:, 0] = amp * np.sin(np.pi * mesh.nodes[:, 0] / (2 * L))
    solver.set_initial_state(u=u0)
    tip = mesh.node_sets["xmax"]
    f1 = np.sqrt(1000.0 / 1e-9) / (4 * L)
    n_steps = int(12 / f1 / model.dt)
    hist = solver.advance(n_steps, probe=lambda s: (s.state.node_u.to_numpy()[tip, 0].mean(),
                                                    s.state.node_v.to_numpy(), s.internal_energy()))
    x = np.array([h[0] for h in hist])
    t = model.dt * np.arange(1, n_steps + 1)
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    tc = t[up] - x[up] * (t[up + 1] - t[up]) / (x[up + 1] - x[up])  # interpolated upward crossings
    period = np.diff(tc).mean()
    assert len(tc) >= 10
    assert abs(1 / period - f1) / f1 < 0.01
    m = model.node_mass_np[:, None]
    v = np.array([h[1] for h in hist])
    ke = 0.5 * np.sum(m * (0.5 * (v[:-1] + v[1:])) ** 2, axis=(1, 2))  # at the integer steps
    total = ke + np.array([h[2] for h in hist])[:-1]
    e0 = total[0]
    assert np.abs(total - e0).max() / e0 < 0.01


def _uniaxial(cell_type, mat, stretch, axis, fibres=None):
    """A block stretched along `axis` by prescribed displacement, symmetry planes, lateral faces free."""
    mesh = box(cell_type, (2, 2, 2), (2.0, 2.0, 2.0))
    names = ("xmin", "ymin", "zmin")
    fixed = [FixedDofs(names[k], (k,)) for k in range(3)] + [FixedDofs(("xmax", "ymax", "zmax")[axis], (axis,))]
    model = Model.from_mesh(mesh, {"block": mat}, fixed=fixed,
                            fibres=None if fibres is None else {"block": np.tile(fibres, (mesh.n_elements, 1))})
    ctrl = model.control().prescribe(("xmax", "ymax", "zmax")[axis], axis, 2.0 * (stretch - 1.0))
    res = Solver(model).solve_step(LoadStep("stretch", ctrl, ramp_steps=300, tol_force=1e-9, tol_disp=1e-9))
    end = mesh.node_sets[("xmax", "ymax", "zmax")[axis]]
    force = res.reactions[end, axis].sum()
    lateral = [(1.0 + res.u[mesh.node_sets[("xmax", "ymax", "zmax")[k]], k].mean() / 2.0) for k in range(3)]
    return force, lateral


@pytest.mark.slow
def test_neo_hooke_uniaxial_stress_closed_form():
    mat = NeoHookean(25.0, 0.45, 1e-9)
    c10, d1 = mat.params()
    lam = 1.2
    for cell_type in ("tetra", "hexahedron"):
        force, stretches = _uniaxial(cell_type, mat, lam, 0)

        def lateral_stress(lt):
            J = lam * lt ** 2
            return 2 * c10 / J * J ** (-2 / 3) * (lt ** 2 - (lam ** 2 + 2 * lt ** 2) / 3) + 2 / d1 * (J - 1)

        lt = brentq(lateral_stress, 0.5, 1.0)
        J = lam * lt ** 2
        sigma = 2 * c10 / J * J ** (-2 / 3) * (lam ** 2 - lt ** 2)  # Cauchy, axial
        assert stretches[1] == pytest.approx(lt, rel=1e-6)
        assert force == pytest.approx(sigma * (2.0 * lt) ** 2, rel=1e-6)  # current area


@pytest.mark.slow
@pytest.mark.parametrize("axis,along", [(0, True), (1, False)])
def test_transversely_isotropic_uniaxial_closed_form(axis, along):
    mat = TransverselyIsotropic(1e-9, G23=20.0 / 2.4)
    lam = 1.05
    E11 = 0.5 * (lam ** 2 - 1)
    force, stretches = _uniaxial("hexahedron", mat, lam, axis, fibres=np.array([1.0, 0.0, 0.0]))
    if along:  # fibre along the load: S = E1 E, lateral E22 = E33 = -nu12 E11
        S = mat.E1 * E11
        lat = [np.sqrt(1 - 2 * mat.nu12 * E11)] * 2
        got = stretches[1:]
    else:  # across: S = E2 E, E11 = -nu21 E22 (nu21 = nu12 E2/E1), E33 = -nu23 E22
        S = mat.E2 * E11
        lat = [np.sqrt(1 - 2 * mat.nu12 * mat.E2 / mat.E1 * E11), np.sqrt(1 - 2 * mat.nu23 * E11)]
        got = [stretches[0], stretches[2]]
    # P11 = lam S acting on the reference area 2 x 2 mm
    assert force == pytest.approx(lam * S * 4.0, rel=1e-6)
    assert got == pytest.approx(lat, rel=1e-6)
