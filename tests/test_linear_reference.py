"""Verification of the NumPy/SciPy reference solver :mod:`tiknee.verify.linear_reference`.

Patch tests to round-off, rigid-body modes, symmetry and definiteness of K, absence of
volumetric locking of the B-bar hexahedron, convergence to Timoshenko beam theory with a
fitted rate, a bar frequency, and the transversely isotropic elasticity matrix.
"""

from __future__ import annotations

from itertools import permutations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from tiknee.verify.linear_reference import (
    element_stress,
    isotropic_voigt,
    lumped_mass,
    reactions,
    solve_linear,
    stiffness_matrix,
    timoshenko_cantilever_tip_deflection,
    transversely_isotropic_voigt,
)

CELLS = ("tetra", "hexahedron")

# ----------------------------------------------------------------------------- meshes

_HEX_CORNERS = (
    (0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)
)
"""Lattice offsets of the VTK hexahedron nodes."""


def _box_hex(nx: int, ny: int, nz: int, size=(1.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Structured box [0, size] of nx*ny*nz hexahedra, VTK order: nodes (n, 3), conn (n_elem, 8)."""
    axes = [np.linspace(0.0, s, n + 1) for s, n in zip(size, (nx, ny, nz))]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    nodes = np.column_stack([X.ravel(order="F"), Y.ravel(order="F"), Z.ravel(order="F")])
    cells = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = (a.ravel() for a in cells)
    conn = np.column_stack(
        [(i + a) + (nx + 1) * ((j + b) + (ny + 1) * (k + c)) for a, b, c in _HEX_CORNERS]
    )
    return nodes, conn


def _kuhn_split() -> np.ndarray:
    """(6, 4) local hex nodes of the Kuhn tetrahedra along the 0-6 diagonal, positive volumes."""
    local = {corner: a for a, corner in enumerate(_HEX_CORNERS)}
    tets = []
    for order in permutations(range(3)):
        path = [np.zeros(3, dtype=int)]
        for axis in order:
            path.append(path[-1] + np.eye(3, dtype=int)[axis])
        tet = [local[tuple(p)] for p in path]
        if np.linalg.det(np.array(path[1:]) - path[0]) < 0.0:
            tet[1], tet[2] = tet[2], tet[1]
        tets.append(tet)
    return np.array(tets)


def _hex_to_tet(conn: np.ndarray) -> np.ndarray:
    """Split each hexahedron into 6 Kuhn tetrahedra (conforming across a structured grid)."""
    return conn[:, _kuhn_split()].reshape(-1, 4)


def _mesh(cell: str, n: tuple[int, int, int], size=(1.0, 1.0, 1.0)) -> tuple[np.ndarray, ...]:
    """Box of hexahedra, or of 6 Kuhn tetrahedra per hexahedron: nodes (n, 3), conn."""
    nodes, conn = _box_hex(*n, size=size)
    return nodes, (_hex_to_tet(conn) if cell == "tetra" else conn)


def _distort(nodes: np.ndarray, h: float, seed: int, interior_only: bool) -> np.ndarray:
    """Move nodes randomly by up to 0.15 h per coordinate (keeps every Jacobian positive)."""
    rng = np.random.default_rng(seed)
    shift = rng.uniform(-0.15 * h, 0.15 * h, nodes.shape)
    if interior_only:
        lo, hi = nodes.min(axis=0), nodes.max(axis=0)
        on_boundary = (np.isclose(nodes, lo) | np.isclose(nodes, hi)).any(axis=1)
        shift[on_boundary] = 0.0
    return nodes + shift


def _oblique_C() -> np.ndarray:
    """A strongly anisotropic C with an oblique axis, so the tests exercise every coupling."""
    return transversely_isotropic_voigt(
        E1=50.0, E2=5.0, G12=2.0, G23=5.0 / 2.6, nu12=0.3, nu23=0.3, axis=[1.0, 2.0, 2.0]
    )


# ----------------------------------------------------------------------------- patch test


@pytest.mark.parametrize("cell", CELLS)
def test_patch_test_linear_field_is_reproduced_to_round_off(cell):
    nodes, conn = _mesh(cell, (4, 4, 4), size=(2.0, 1.5, 1.0))
    nodes = _distort(nodes, h=0.25, seed=1, interior_only=True)
    C = _oblique_C()
    rng = np.random.default_rng(2)
    A, c = rng.normal(scale=1e-2, size=(3, 3)), rng.normal(scale=1e-2, size=3)
    u_exact = nodes @ A.T + c

    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    boundary = np.flatnonzero((np.isclose(nodes, lo) | np.isclose(nodes, hi)).any(axis=1))
    fixed = (3 * boundary[:, None] + np.arange(3)).ravel()
    blocks = [(cell, conn, C)]
    K = stiffness_matrix(nodes, blocks)
    f = np.zeros_like(nodes)
    u = solve_linear(K, f, fixed, u_exact.ravel()[fixed])

    assert len(boundary) < len(nodes)  # there are interior nodes to solve for
    assert np.abs(u - u_exact).max() <= 1e-10 * np.abs(u_exact).max()

    G = A + A.T  # engineering strains of the exact field
    eps = np.array([A[0, 0], A[1, 1], A[2, 2], G[1, 2], G[0, 2], G[0, 1]])
    (stress,) = element_stress(nodes, blocks, u)
    assert stress.shape == (conn.shape[0], 6)
    sigma = C @ eps
    assert np.abs(stress - sigma).max() <= 1e-10 * np.abs(sigma).max()

    r = reactions(K, u, f)
    interior = np.setdiff1d(np.arange(len(nodes)), boundary)
    scale = np.abs(r).max()
    assert np.abs(r[interior]).max() <= 1e-10 * scale  # equilibrium at free nodes
    assert np.abs(r.sum(axis=0)).max() <= 1e-10 * scale  # no body force: reactions balance


def test_per_element_C_stack_equals_single_C():
    nodes, conn = _mesh("hexahedron", (2, 2, 1))
    C = _oblique_C()
    K1 = stiffness_matrix(nodes, [("hexahedron", conn, C)])
    K2 = stiffness_matrix(nodes, [("hexahedron", conn, np.broadcast_to(C, (conn.shape[0], 6, 6)))])
    K3 = stiffness_matrix(nodes, [("hexahedron", conn[:1], C), ("hexahedron", conn[1:], C)])
    assert abs(K1 - K2).max() <= 1e-13 * abs(K1).max()
    assert abs(K1 - K3).max() <= 1e-13 * abs(K1).max()  # blocks add up


def test_chunked_and_grouped_assembly_matches_one_pass(monkeypatch):
    from tiknee.verify import linear_reference as lr

    nodes, conn = _mesh("hexahedron", (3, 2, 2))
    nodes = _distort(nodes, h=0.5, seed=6, interior_only=True)
    scale = np.linspace(1.0, 3.0, conn.shape[0])
    C = scale[:, None, None] * _oblique_C()  # a different C in every element
    rho = 1e-9 * scale
    u = np.random.default_rng(7).normal(size=nodes.shape)
    blocks = [("hexahedron", conn, C)]
    K1, s1 = stiffness_matrix(nodes, blocks), element_stress(nodes, blocks, u)[0]
    m1 = lumped_mass(nodes, [("hexahedron", conn, rho)])
    monkeypatch.setattr(lr, "_CHUNK", 2)
    monkeypatch.setattr(lr, "_GROUP", 5)
    K2, s2 = stiffness_matrix(nodes, blocks), element_stress(nodes, blocks, u)[0]
    m2 = lumped_mass(nodes, [("hexahedron", conn, rho)])
    assert abs(K1 - K2).max() <= 1e-13 * abs(K1).max()
    assert np.abs(s1 - s2).max() <= 1e-13 * np.abs(s1).max()
    assert np.abs(m1 - m2).max() <= 1e-13 * m1.max()


# ----------------------------------------------------------------------------- K properties


def _rigid_modes(nodes: np.ndarray) -> np.ndarray:
    """(6, n, 3): three translations and three infinitesimal rotations w x (x - x_mean)."""
    x = nodes - nodes.mean(axis=0)
    modes = [np.broadcast_to(e, nodes.shape) for e in np.eye(3)]
    modes += [np.cross(w, x) for w in np.eye(3)]
    return np.array(modes)


@pytest.mark.parametrize("cell", CELLS)
def test_rigid_body_modes_give_zero_force(cell):
    nodes, conn = _mesh(cell, (3, 2, 2))
    nodes = _distort(nodes, h=0.5, seed=3, interior_only=False)
    K = stiffness_matrix(nodes, [(cell, conn, _oblique_C())])
    K_norm = spla.norm(K)
    for u in _rigid_modes(nodes):
        assert np.linalg.norm(K @ u.ravel()) <= 1e-12 * K_norm * np.linalg.norm(u)


@pytest.mark.parametrize("cell", CELLS)
def test_K_is_symmetric_positive_semidefinite_with_six_zero_modes(cell):
    nodes, conn = _mesh(cell, (2, 2, 2))
    nodes = _distort(nodes, h=0.5, seed=4, interior_only=False)
    K = stiffness_matrix(nodes, [(cell, conn, isotropic_voigt(100.0, 0.3))])
    assert isinstance(K, sp.csr_matrix) and K.shape == (3 * len(nodes),) * 2
    assert abs(K - K.T).max() <= 1e-13 * abs(K).max()
    lam = np.linalg.eigvalsh(K.toarray())
    tol = 1e-10 * lam.max()
    assert lam.min() >= -tol
    assert np.count_nonzero(lam < tol) == 6


# ----------------------------------------------------------------------------- cantilever


def _parabolic_face_weights(nodes: np.ndarray, face: np.ndarray, b: float, h: float) -> np.ndarray:
    """Consistent nodal weights (sum 1) of the shear traction 6 z (h - z) / (b h^3) on a grid face.

    Tensor product of the trapezoid weights in y and the exact (2-point Gauss) integrals of
    the parabola against the 1D hat functions in z.
    """
    y, z = nodes[face, 1], nodes[face, 2]
    ys, zs = np.unique(y), np.unique(z)
    wy = np.zeros(ys.size)
    wy[:-1] += np.diff(ys) / 2
    wy[1:] += np.diff(ys) / 2
    wz = np.zeros(zs.size)
    gauss = np.array([-1.0, 1.0]) / np.sqrt(3.0)
    for k in range(zs.size - 1):
        z0, z1 = zs[k], zs[k + 1]
        zq = 0.5 * (z0 + z1) + 0.5 * (z1 - z0) * gauss
        tau = 6.0 * zq * (h - zq) / h**3
        wz[k] += 0.5 * (z1 - z0) * np.sum(tau * (z1 - zq) / (z1 - z0))
        wz[k + 1] += 0.5 * (z1 - z0) * np.sum(tau * (zq - z0) / (z1 - z0))
    return (wy / b)[np.searchsorted(ys, y)] * wz[np.searchsorted(zs, z)]


def _cantilever_deflection(cell: str, m: int, nu: float, L=10.0, b=1.0, h=1.0, E=1000.0) -> float:
    """Tip deflection of a cantilever with m elements through b and h and 10 m along L.

    The root is modelled as the mid-plane of a simply supported beam of length 2 L under a
    central load 2 P, whose centre deflection 2P (2L)^3 / (48 E I) + 2P (2L) / (4 k_s G A)
    equals the cantilever's P L^3 / (3 E I) + P L / (k_s G A): on x = 0 the symmetry
    condition u_x = 0 with a parabolic shear traction -P, at x = L a parabolic traction +P.
    The load is self-equilibrated (u_x = 0 carries the moment), so the three DOFs that remove
    the remaining rigid motions carry no force. Unlike a full clamp this has no clamped-free
    edge singularity (fully clamped, the hex error fell only like h^0.75 here), so
    the FE error converges at the regular rate. The deflection is the work-conjugate f.u / P.
    """
    nodes, conn = _mesh(cell, (int(round(L / h * m)), m, m), size=(L, b, h))  # ~cubic elements
    K = stiffness_matrix(nodes, [(cell, conn, isotropic_voigt(E, nu))])
    root = np.flatnonzero(np.isclose(nodes[:, 0], 0.0))
    tip = np.flatnonzero(np.isclose(nodes[:, 0], L))
    P = 1.0
    f = np.zeros_like(nodes)
    f[tip, 2] = P * _parabolic_face_weights(nodes, tip, b, h)
    f[root, 2] = -P * _parabolic_face_weights(nodes, root, b, h)

    def root_node(y, z):
        at = np.isclose(nodes[:, 0], 0.0) & np.isclose(nodes[:, 1], y) & np.isclose(nodes[:, 2], z)
        return np.flatnonzero(at)[0]

    low, high = root_node(0.0, 0.0), root_node(0.0, h)
    fixed = np.concatenate([3 * root, [3 * low + 1, 3 * low + 2, 3 * high + 1]])
    u = solve_linear(K, f, fixed)
    r = reactions(K, u, f)
    assert np.abs(r[[low, high], 1:]).max() <= 1e-8 * P  # the rigid-motion supports carry nothing
    return float(np.sum(f * u) / P)


def test_bbar_hexahedron_does_not_lock_near_incompressibility():
    nu = 0.49
    ref = timoshenko_cantilever_tip_deflection(1.0, 10.0, 1000.0, nu, 1.0, 1.0)
    hex_defl = _cantilever_deflection("hexahedron", 3, nu)
    tet_defl = _cantilever_deflection("tetra", 3, nu)  # linear tetrahedra lock (~ -80 % here)
    assert abs(hex_defl / ref - 1.0) < 0.10
    assert tet_defl < hex_defl


def test_hexahedron_cantilever_converges_to_timoshenko():
    nu = 0.3
    ref = timoshenko_cantilever_tip_deflection(1.0, 10.0, 1000.0, nu, 1.0, 1.0)
    m = np.array([3, 4, 6, 8])
    err = np.array([abs(_cantilever_deflection("hexahedron", int(k), nu) / ref - 1.0) for k in m])
    rate = np.polyfit(np.log(1.0 / m), np.log(err), 1)[0]
    assert np.all(np.diff(err) < 0.0)
    assert rate >= 1.5
    assert err[-1] < 5e-3


# ----------------------------------------------------------------------------- mass


@pytest.mark.parametrize("cell", CELLS)
def test_lumped_mass_total_and_corner_share(cell):
    nodes, conn = _mesh(cell, (2, 3, 1), size=(2.0, 3.0, 0.5))
    nodes = _distort(nodes, h=0.5, seed=5, interior_only=True)
    rho = 1.1e-9
    m = lumped_mass(nodes, [(cell, conn, rho)])
    assert m.shape == (len(nodes),) and np.all(m > 0.0)
    assert np.isclose(m.sum(), rho * 3.0, rtol=1e-12)  # interior moves keep the box volume


def test_lumped_mass_hexahedron_splits_a_brick_equally():
    nodes, conn = _mesh("hexahedron", (1, 1, 1), size=(2.0, 3.0, 0.5))
    m = lumped_mass(nodes, [("hexahedron", conn, np.array([2e-9]))])
    np.testing.assert_allclose(m, 2e-9 * 3.0 / 8.0, rtol=1e-12)


def test_axial_bar_frequency():
    # Fixed-free bar at nu = 0 with lateral DOFs fixed: 1D, f1 = sqrt(E / rho) / (4 L).
    L, E, rho, n = 10.0, 1000.0, 1e-9, 20
    nodes, conn = _mesh("hexahedron", (n, 1, 1), size=(L, 1.0, 1.0))
    blocks = [("hexahedron", conn, isotropic_voigt(E, 0.0))]
    K = stiffness_matrix(nodes, blocks)
    M = np.repeat(lumped_mass(nodes, [("hexahedron", conn, rho)]), 3)
    free = np.flatnonzero(~np.isclose(nodes[:, 0], 0.0)) * 3  # axial DOFs off the root
    Kf = K[free][:, free]
    lam = spla.eigsh(Kf, k=1, M=sp.diags(M[free]), sigma=0.0, which="LM")[0][0]
    f_fe, f_exact = np.sqrt(lam) / (2.0 * np.pi), np.sqrt(E / rho) / (4.0 * L)
    # lumped-mass linear elements: f_fe/f = sin(pi/(4n)) 4n/pi, below the exact value, O(h^2)
    assert np.isclose(f_fe / f_exact, np.sin(np.pi / (4 * n)) * 4 * n / np.pi, rtol=1e-8)


# ----------------------------------------------------------------------------- materials


def _uniaxial_modulus(C: np.ndarray, d: np.ndarray) -> float:
    """1 / (n . S . n) for stress along unit d, n = d d in Voigt form (engineering shear)."""
    n = np.array([d[0] ** 2, d[1] ** 2, d[2] ** 2, d[1] * d[2], d[0] * d[2], d[0] * d[1]])
    return 1.0 / (n @ np.linalg.solve(C, n))


def test_isotropic_voigt_uniaxial_values():
    C = isotropic_voigt(200.0, 0.25)
    S = np.linalg.inv(C)
    assert np.isclose(1.0 / S[0, 0], 200.0) and np.isclose(-S[0, 1] / S[0, 0], 0.25)
    assert np.isclose(C[3, 3], 200.0 / 2.5) and np.allclose(C, C.T)


def test_transversely_isotropic_moduli_along_and_across_axis():
    E1, E2, G12, nu12, nu23 = 50.0, 5.0, 2.0, 0.3, 0.25
    G23 = E2 / (2 * (1 + nu23))
    # along x: read the compliance directly
    S = np.linalg.inv(transversely_isotropic_voigt(E1, E2, G12, G23, nu12, nu23, [1, 0, 0]))
    assert np.isclose(1 / S[0, 0], E1)
    assert np.isclose(1 / S[1, 1], E2) and np.isclose(1 / S[2, 2], E2)
    assert np.isclose(-S[0, 1] * E1, nu12) and np.isclose(-S[1, 2] * E2, nu23)
    assert np.isclose(1 / S[5, 5], G12) and np.isclose(1 / S[4, 4], G12)
    assert np.isclose(1 / S[3, 3], G23)
    # along an oblique axis: directional moduli
    a = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    C = transversely_isotropic_voigt(E1, E2, G12, G23, nu12, nu23, a)
    t = np.cross(a, [0.0, 0.0, 1.0])
    t /= np.linalg.norm(t)
    assert np.isclose(_uniaxial_modulus(C, a), E1, rtol=1e-12)
    assert np.isclose(_uniaxial_modulus(C, t), E2, rtol=1e-12)
    assert np.isclose(_uniaxial_modulus(C, np.cross(a, t)), E2, rtol=1e-12)
    assert np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > 0)


def test_transversely_isotropic_is_invariant_to_transverse_basis():
    args = (50.0, 5.0, 2.0, 5.0 / 2.6, 0.3, 0.3, [0.3, 0.4, 0.8])
    C_default = transversely_isotropic_voigt(*args)
    for tr in ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.2, -0.7, 0.1]):
        C = transversely_isotropic_voigt(*args, transverse=tr)
        assert np.abs(C - C_default).max() <= 1e-12 * np.abs(C_default).max()


def test_transversely_isotropic_reduces_to_isotropic():
    E, nu = 10.0, 0.35
    G = E / (2 * (1 + nu))
    C = transversely_isotropic_voigt(E, E, G, G, nu, nu, [0.6, 0.0, 0.8])
    np.testing.assert_allclose(C, isotropic_voigt(E, nu), atol=1e-12 * E)


def test_transversely_isotropic_rejects_inconsistent_G23():
    with pytest.raises(ValueError, match="G23"):
        transversely_isotropic_voigt(50.0, 5.0, 2.0, 3.0, 0.3, 0.3, [1, 0, 0])


# ----------------------------------------------------------------------------- analytic, errors


def test_timoshenko_formula_terms():
    P, L, E, nu, b, h = 2.0, 10.0, 1000.0, 0.3, 1.0, 2.0
    inertia, G, k_s = b * h**3 / 12, E / 2.6, 10 * 1.3 / (12 + 11 * 0.3)
    expected = P * L**3 / (3 * E * inertia) + P * L / (k_s * G * b * h)
    assert np.isclose(timoshenko_cantilever_tip_deflection(P, L, E, nu, b, h), expected, rtol=1e-14)
    # Euler-Bernoulli limit when shear stiffness is infinite
    eb = timoshenko_cantilever_tip_deflection(P, L, E, nu, b, h, shear_coefficient=1e30)
    assert np.isclose(eb, P * L**3 / (3 * E * inertia), rtol=1e-14)


def test_inverted_element_and_repeated_dofs_are_rejected():
    nodes, conn = _mesh("hexahedron", (1, 1, 1))
    with pytest.raises(ValueError, match="Jacobian"):
        flipped = conn[:, [4, 5, 6, 7, 0, 1, 2, 3]]
        stiffness_matrix(nodes, [("hexahedron", flipped, isotropic_voigt(1.0, 0.3))])
    K = stiffness_matrix(nodes, [("hexahedron", conn, isotropic_voigt(1.0, 0.3))])
    with pytest.raises(ValueError, match="repeated"):
        solve_linear(K, np.zeros_like(nodes), [0, 1, 1])
    with pytest.raises(RuntimeError, match="rigid-body"):
        solve_linear(K, np.ones_like(nodes), [0, 1, 2])  # rotations about node 0 remain free
