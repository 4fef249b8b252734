"""Material laws: Taichi functions against their NumPy twins, energies against stresses, and the
small-strain limit against Hooke's law (the independent linear reference)."""

import numpy as np
import pytest
import taichi as ti

from tiknee.materials import (LigamentBundle, LinearElastic, NeoHookean, StVenantKirchhoff, TransverselyIsotropic,
                              c10_d1_from_e_nu, circumferential_fibres)
from tiknee.materials import ti_math
from tiknee.verify.linear_reference import isotropic_voigt, transversely_isotropic_voigt

MATERIALS = [LinearElastic(25.0, 0.3, 1e-9), NeoHookean(25.0, 0.45, 1e-9), StVenantKirchhoff(1000.0, 0.3, 2e-9),
             TransverselyIsotropic(1e-9), LigamentBundle(25.0, 0.45, 1e-9, prestrain=0.04, compression=0.2),
             LigamentBundle(25.0, 0.45, 1e-9, prestrain=-0.03, compression=0.0)]
FIBRE = np.array([0.36, 0.48, 0.8])


def _random_F(n, rng, size=0.2):
    F = np.eye(3) + size * rng.uniform(-1, 1, (n, 3, 3))
    return F[np.linalg.det(F) > 0.3]


def _taichi_pk1_energy(mat, F, a):
    n = len(F)
    Fin = ti.Matrix.ndarray(3, 3, float, n)
    Fin.from_numpy(F)
    P = ti.Matrix.ndarray(3, 3, float, n)
    W = ti.ndarray(float, n)
    p = ti.ndarray(float, mat.n_params)
    p.from_numpy(mat.params())
    pk1, energy = mat.ti_pk1, mat.ti_energy
    npar = mat.n_params

    @ti.kernel
    def run(Fin: ti.types.ndarray(dtype=ti.types.matrix(3, 3, float), ndim=1),
            P: ti.types.ndarray(dtype=ti.types.matrix(3, 3, float), ndim=1),
            W: ti.types.ndarray(dtype=float, ndim=1), p: ti.types.ndarray(dtype=float, ndim=1),
            a0: float, a1: float, a2: float):
        for i in range(Fin.shape[0]):
            pv = ti.Vector([p[k] for k in ti.static(range(npar))])
            av = ti.Vector([a0, a1, a2])
            P[i] = pk1(Fin[i], av, pv)
            W[i] = energy(Fin[i], av, pv)

    run(Fin, P, W, p, *a)
    return P.to_numpy(), W.to_numpy()


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: type(m).__name__)
def test_taichi_matches_numpy_twin(mat):
    F = _random_F(200, np.random.default_rng(1))
    a = FIBRE / np.linalg.norm(FIBRE)
    P_ti, W_ti = _taichi_pk1_energy(mat, F, a)
    P_np, W_np = mat.pk1_np(F, a), mat.energy_np(F, a)
    assert np.allclose(P_ti, P_np, rtol=1e-12, atol=1e-12 * np.abs(P_np).max())
    assert np.allclose(W_ti, W_np, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("mat", MATERIALS, ids=lambda m: type(m).__name__)
def test_pk1_is_energy_derivative_and_objective(mat):
    rng = np.random.default_rng(2)
    a = FIBRE / np.linalg.norm(FIBRE)
    F = _random_F(5, rng)
    h = 1e-6
    for Fi in F:
        P = mat.pk1_np(Fi, a)
        dW = np.zeros((3, 3))
        for i in range(3):
            for j in range(3):
                E = np.zeros((3, 3))
                E[i, j] = h
                dW[i, j] = (mat.energy_np(Fi + E, a) - mat.energy_np(Fi - E, a)) / (2 * h)
        assert np.allclose(dW, P, rtol=1e-6, atol=1e-7 * np.abs(P).max())
        if isinstance(mat, LinearElastic):
            continue  # small-strain elasticity is not frame-indifferent, by design (verification only)
        # frame indifference: P(QF) = Q P(F) for any rotation Q
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        Q *= np.sign(np.linalg.det(Q))
        assert np.allclose(mat.pk1_np(Q @ Fi, a), Q @ P, atol=1e-10 * np.abs(P).max())


def test_neo_hooke_coefficients_follow_paper_equations():
    # Mootanah 2014 Eqs. 1-4 for cartilage-like E = 25 MPa, nu = 0.45
    c10, d1 = c10_d1_from_e_nu(25.0, 0.45)
    K0 = 25.0 / (3 * (1 - 2 * 0.45))
    mu0 = 25.0 / (2 * 1.45)
    assert c10 == pytest.approx(mu0 / 2, rel=1e-15)
    assert d1 == pytest.approx(2 / K0, rel=1e-15)


def _tangent_voigt(mat, a, h=1e-7):
    """Small-strain tangent (6x6, engineering shear) by central differences of the NumPy twin."""
    pairs = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
    C = np.zeros((6, 6))
    for col, (k, m) in enumerate(pairs):
        eps = np.zeros((3, 3))
        g = h if k == m else h / 2  # engineering shear strain h
        eps[k, m] += g
        eps[m, k] += g if k != m else 0.0
        dP = (mat.pk1_np(np.eye(3) + eps, a) - mat.pk1_np(np.eye(3) - eps, a)) / (2 * h)
        C[:, col] = [dP[i, j] for i, j in pairs]
    return C


def test_small_strain_limit_is_hooke():
    a = FIBRE / np.linalg.norm(FIBRE)
    for mat, C_ref in [(NeoHookean(25.0, 0.45, 1e-9), isotropic_voigt(25.0, 0.45)),
                       (StVenantKirchhoff(1000.0, 0.3, 1e-9), isotropic_voigt(1000.0, 0.3)),
                       (TransverselyIsotropic(1e-9),
                        transversely_isotropic_voigt(120.0, 20.0, 57.7, 20.0 / 2.4, 0.3, 0.2, a))]:
        if isinstance(mat, TransverselyIsotropic):
            mat = TransverselyIsotropic(1e-9, G23=20.0 / 2.4)
        C = _tangent_voigt(mat, a)
        assert np.allclose(C, C_ref, rtol=1e-6, atol=1e-6 * np.abs(C_ref).max())


def test_inv_cbrt_matches_pow_to_rounding():
    """J^(-1/3) without pow (tiknee.materials.ti_math.inv_cbrt) against 80-bit arithmetic, on both
    sides of its polynomial branch and far from J = 1. The bound, 2 units in the last place of
    float64, is what two Newton steps from the degree-4 polynomial leave after their own rounding
    (measured: under 1 unit); pow itself is within half a unit. J <= 0 gives what pow gives:
    inf at 0, NaN below."""
    if ti.lang.impl.current_cfg().default_fp != ti.f64:
        pytest.skip("float64 rounding bound")
    edge = ti_math.INV_CBRT_POLY
    near_edge = edge * np.outer([-1.0, 1.0], 1.0 + np.linspace(-1e-3, 1e-3, 41)).ravel()
    J = np.concatenate([1.0 + np.random.default_rng(3).uniform(-edge, edge, 200_000), 1.0 + near_edge,
                        np.geomspace(1e-6, 1e6, 1001), [1.0, 0.0, -0.5]])
    Jin, out = ti.ndarray(float, len(J)), ti.ndarray(float, len(J))
    Jin.from_numpy(J)

    @ti.kernel
    def run(Jin: ti.types.ndarray(dtype=float, ndim=1), out: ti.types.ndarray(dtype=float, ndim=1)):
        for i in range(Jin.shape[0]):
            out[i] = ti_math.inv_cbrt(Jin[i])

    run(Jin, out)
    y = out.to_numpy()
    pos = J > 0
    assert np.isinf(y[J == 0]).all() and np.isnan(y[J < 0]).all()
    exact = np.longdouble(J[pos]) ** (np.longdouble(-1) / 3)
    rel = np.abs((np.longdouble(y[pos]) - exact) / exact)
    assert float(rel.max()) <= 2 * np.finfo(np.float64).eps


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match=r"NeoHookean\.nu"):
        NeoHookean(25.0, 0.5, 1e-9)
    with pytest.raises(ValueError, match=r"StVenantKirchhoff\.E"):
        StVenantKirchhoff(-1.0, 0.3, 1e-9)
    with pytest.raises(ValueError, match="not positive definite"):  # consistent G23, unstable constants
        TransverselyIsotropic(1e-9, E1=5.0, nu12=0.9, nu23=0.2, G23=20.0 / 2.4)
    with pytest.raises(ValueError, match=r"G23 = E2 / \(2 \(1 \+ nu23\)\) = 5\.0251"):  # G23 not E2's
        TransverselyIsotropic(1e-9, nu23=0.99)
    TransverselyIsotropic(1e-9, G23=8.33)  # the paper's rounded 8.333 is taken


def test_circumferential_fibres():
    pts = np.array([[1.0, 0, 0], [0, 2.0, 0], [-1.0, 0, 5.0]])
    f = circumferential_fibres(pts, np.zeros(3), np.array([0, 0, 1.0]))
    assert np.allclose(f, [[0, 1, 0], [-1, 0, 0], [0, -1, 0]])
    with pytest.raises(ValueError, match="on the axis"):
        circumferential_fibres(np.array([[0, 0, 3.0]]), np.zeros(3), np.array([0, 0, 1.0]))


def _uniaxial_stress(mat, stretch, axis):
    """(axial nominal stress, lateral stretch) of ``mat`` stretched by ``stretch`` along ``axis``
    with its lateral faces free (the lateral stretch solving zero lateral stress, by bisection)."""
    a = axis / np.linalg.norm(axis)
    aa = np.outer(a, a)
    lateral = np.linalg.svd(np.eye(3) - aa)[0][:, 0]

    def P(s):
        return mat.pk1_np(stretch * aa + s * (np.eye(3) - aa), a)

    lo, hi = 0.5, 1.5
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if lateral @ P(mid) @ lateral > 0 else (mid, hi)
    s = 0.5 * (lo + hi)
    return float(a @ P(s) @ a), s


def test_ligament_bundle_is_the_neo_hookean_without_prestrain_and_with_all_its_compression():
    a = FIBRE / np.linalg.norm(FIBRE)
    F = _random_F(200, np.random.default_rng(3))
    bundle, solid = LigamentBundle(25.0, 0.45, 1e-9), NeoHookean(25.0, 0.45, 1e-9)
    P_ti, W_ti = _taichi_pk1_energy(bundle, F, a)
    Pn_ti, Wn_ti = _taichi_pk1_energy(solid, F, a)
    assert np.allclose(P_ti, Pn_ti, rtol=1e-13, atol=1e-13 * np.abs(Pn_ti).max())
    assert np.allclose(W_ti, Wn_ti, rtol=1e-13, atol=1e-15)


def test_ligament_bundle_prestrain_sets_its_stress_free_length():
    """The stress-free state is the mesh shortened by 1 + e0 along the axis (F = G^-1); held at
    the mesh's length with its sides free, the bundle pulls with the neo-Hookean's uniaxial stress
    at the stretch 1 + e0 (a slack one pushes, unless its compression is taken away)."""
    axis = np.array([0.2, -0.5, 0.84])
    a = axis / np.linalg.norm(axis)
    aa = np.outer(a, a)
    for e0 in (0.05, -0.04):
        for c in (1.0, 0.3):
            bundle = LigamentBundle(40.0, 0.45, 1e-9, prestrain=e0, compression=c)
            G_inv = aa / (1.0 + e0) + np.sqrt(1.0 + e0) * (np.eye(3) - aa)
            assert np.abs(bundle.pk1_np(G_inv, a)).max() < 1e-12
            held, _ = _uniaxial_stress(bundle, 1.0, axis)
            solid = LigamentBundle(40.0, 0.45, 1e-9, compression=c)
            free, _ = _uniaxial_stress(solid, 1.0 + e0, axis)  # the same stress-free bundle, stretched to the mesh
            # nominal stresses: the held one per mesh section, which is the stress-free section
            # over lam0 (G's lateral stretch lam0^-1/2, squared)
            assert held == pytest.approx(free * (1.0 + e0), rel=1e-6)
            assert np.sign(held) == np.sign(e0)


def test_ligament_bundle_without_compression_carries_no_small_compression():
    """With c = 0 a bundle free to bulge carries no axial load in small compression (second order
    in the strain), with c = 1 the solid's E times the strain; in tension both are the solid."""
    axis = np.array([0.6, 0.0, 0.8])
    E, strain = 40.0, 1e-3
    slack = LigamentBundle(E, 0.45, 1e-9, compression=0.0)
    solid = LigamentBundle(E, 0.45, 1e-9)
    assert _uniaxial_stress(solid, 1.0 - strain, axis)[0] == pytest.approx(-E * strain, rel=5e-3)
    assert abs(_uniaxial_stress(slack, 1.0 - strain, axis)[0]) < 5e-3 * E * strain
    assert _uniaxial_stress(slack, 1.0 + strain, axis)[0] == pytest.approx(
        _uniaxial_stress(solid, 1.0 + strain, axis)[0], rel=1e-12)
    half = LigamentBundle(E, 0.45, 1e-9, compression=0.5)
    assert _uniaxial_stress(half, 1.0 - strain, axis)[0] == pytest.approx(-0.5 * E * strain, rel=1e-2)


def test_ligament_bundle_tangent_is_positive_semi_definite_at_the_reference_state():
    """At F = I the correction takes away at most E along the axis, the isotropic solid's least
    axial stiffness, so the tangent over symmetric strains keeps no negative eigenvalue, on the
    compressed side of the kink (where the correction acts) and on the stretched one. (Away from
    F = I it can: see the module docstring.) Finite differences of the stress, step 1e-8."""
    axis = np.array([0.2, -0.5, 0.84])
    a = axis / np.linalg.norm(axis)
    sym = []
    for i in range(3):
        for j in range(i, 3):
            m = np.zeros((3, 3))
            m[i, j] = m[j, i] = 1.0
            sym.append(m.ravel() / np.linalg.norm(m))
    sym = np.array(sym).T
    E, h = 40.0, 1e-8
    for c in (0.0, 0.5, 1.0):
        bundle = LigamentBundle(E, 0.45, 1e-9, compression=c)
        for side in (-1.0, 1.0):
            F0 = np.eye(3) + side * 1e-6 * np.outer(a, a)
            H = np.zeros((9, 9))
            for k in range(9):
                d = np.zeros(9)
                d[k] = h
                H[:, k] = (bundle.pk1_np((F0.ravel() + d).reshape(3, 3), a)
                           - bundle.pk1_np((F0.ravel() - d).reshape(3, 3), a)).ravel() / (2 * h)
            least = np.linalg.eigvalsh(sym.T @ (0.5 * (H + H.T)) @ sym).min()
            # c = 0 on the compressed side: the uniaxial mode keeps no stiffness (7e-6 E here, from
            # the 1e-6 offset); stretched, the correction is off and the least is the solid's 2 mu
            assert least > -1e-5 * E, (c, side, least)
            if side > 0:
                assert least == pytest.approx(E / (1.0 + 0.45), rel=1e-4), (c, least)


def test_ligament_bundle_refuses_bad_settings_by_name():
    with pytest.raises(ValueError, match="prestrain"):
        LigamentBundle(40.0, 0.45, 1e-9, prestrain=0.7)
    with pytest.raises(ValueError, match="compression"):
        LigamentBundle(40.0, 0.45, 1e-9, compression=1.5)
