"""Small-strain linear finite elements in the classic B-matrix form: the reference solver.

This module is written from scratch in NumPy/SciPy and shares no code with the Taichi
solver, which it exists to check. It assembles a global sparse stiffness
``K = sum_e int B^T C B dV`` (Hughes 2000, *The Finite Element Method*, ch. 2 and 3;
Zienkiewicz, Taylor & Zhu 2013, ch. 6), solves ``K u = f`` with prescribed displacements by
a partitioned sparse direct solve, and recovers element stresses and lumped masses.

Elements (node orders as in VTK, ``VTK_TETRA`` = 10 and ``VTK_HEXAHEDRON`` = 12):

- ``"tetra"``: 4-node linear tetrahedron, constant strain, exact one-point integration.
- ``"hexahedron"``: 8-node trilinear brick, 2x2x2 Gauss rule, with the B-bar mean-dilatation
  method (Hughes 1980, "Generalization of selective integration procedures to anisotropic
  and nonlinear media", Int. J. Numer. Meth. Eng. 15, 1413-1418): the volumetric part of
  ``B`` at every Gauss point is replaced by its element volume average, so the element does
  not lock volumetrically as nu -> 0.5. (It still shows shear locking in coarse bending
  meshes, as every fully integrated trilinear brick does.)

Conventions (:mod:`tiknee.conventions`): units mm, N, MPa, tonne/mm^3; Voigt order
(xx, yy, zz, yz, xz, xy) with engineering shear strains; global DOF ``3 * node + component``.

A *block* is a tuple ``(cell_type, conn, C)`` with ``conn`` an (n_elem, 4 or 8) integer
array of node indices and ``C`` one (6, 6) elasticity matrix in MPa or an (n_elem, 6, 6)
stack of them, one per element.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from tiknee.conventions import VOIGT_PAIRS

Block = tuple[str, ArrayLike, ArrayLike]
"""``(cell_type, conn, C)``: see the module docstring."""

NODES_PER_CELL = {"tetra": 4, "hexahedron": 8}
"""Number of nodes of each supported cell type."""

HEX_NATURAL_COORDS = np.array(
    [
        [-1.0, -1.0, -1.0],
        [1.0, -1.0, -1.0],
        [1.0, 1.0, -1.0],
        [-1.0, 1.0, -1.0],
        [-1.0, -1.0, 1.0],
        [1.0, -1.0, 1.0],
        [1.0, 1.0, 1.0],
        [-1.0, 1.0, 1.0],
    ]
)
"""(8, 3) natural coordinates of the hexahedron nodes in VTK order."""

_TET_DN = np.array([[-1.0, -1.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
"""(4, 3) derivatives of N = (1 - r - s - t, r, s, t) with respect to (r, s, t)."""

_CHUNK = 1024
"""Elements whose B matrices are formed at a time: (1024, 8, 6, 24) doubles are ~9 MB, small
enough for the allocator to reuse memory between chunks; measured faster than 8192."""

_SINGULAR_PIVOT_RATIO = 1e-12
"""Smallest/largest LU pivot below which :func:`solve_linear` calls ``K_FF`` singular."""

_GROUP = 16384
"""Elements whose stiffness entries are summed into a sparse matrix at a time (~75 MB of values)."""


# --------------------------------------------------------------------------- materials


def isotropic_voigt(E: float, nu: float) -> NDArray[np.float64]:
    """Isotropic linear elasticity matrix in Voigt form.

    Parameters
    ----------
    E : float
        Young's modulus, MPa (> 0).
    nu : float
        Poisson's ratio, in (-1, 0.5).

    Returns
    -------
    C : ndarray, shape (6, 6)
        ``sigma = C @ eps`` with sigma, eps in Voigt order (xx, yy, zz, yz, xz, xy) and
        engineering shear strains; MPa.
    """
    if not E > 0.0:
        raise ValueError(f"E = {E!r}: expected a Young's modulus > 0 MPa")
    if not -1.0 < nu < 0.5:
        raise ValueError(f"nu = {nu!r}: expected a Poisson's ratio in (-1, 0.5)")
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu = E / (2.0 * (1.0 + nu))
    C = np.zeros((6, 6))
    C[:3, :3] = lam
    C[np.arange(3), np.arange(3)] += 2.0 * mu
    C[np.arange(3, 6), np.arange(3, 6)] = mu
    return C


def _tensor_from_voigt(C: NDArray[np.float64]) -> NDArray[np.float64]:
    """(6, 6) stiffness in Voigt form -> (3, 3, 3, 3) tensor (no factors: engineering shear)."""
    T = np.empty((3, 3, 3, 3))
    for row, (i, j) in enumerate(VOIGT_PAIRS):
        for col, (k, m) in enumerate(VOIGT_PAIRS):
            for a, b in {(i, j), (j, i)}:
                for c, d in {(k, m), (m, k)}:
                    T[a, b, c, d] = C[row, col]
    return T


def _voigt_from_tensor(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """(3, 3, 3, 3) stiffness tensor -> (6, 6) Voigt form."""
    idx = np.array(VOIGT_PAIRS)
    return T[idx[:, 0][:, None], idx[:, 1][:, None], idx[:, 0][None, :], idx[:, 1][None, :]]


def _material_basis(axis: ArrayLike, transverse: ArrayLike | None) -> NDArray[np.float64]:
    """(3, 3) rotation whose columns are the material axes (fibre, t2, t3) in global coords."""
    a = np.asarray(axis, dtype=float).reshape(3)
    norm = np.linalg.norm(a)
    if not norm > 0.0:
        raise ValueError(f"axis = {axis!r}: expected a non-zero 3-vector")
    a = a / norm
    if transverse is None:
        t = np.eye(3)[np.argmin(np.abs(a))]  # the global axis least aligned with the fibre
    else:
        t = np.asarray(transverse, dtype=float).reshape(3)
    t = t - (t @ a) * a
    if not np.linalg.norm(t) > 1e-12:
        raise ValueError(f"transverse = {transverse!r}: expected a vector not parallel to axis")
    t = t / np.linalg.norm(t)
    return np.column_stack([a, t, np.cross(a, t)])


def transversely_isotropic_voigt(
    E1: float,
    E2: float,
    G12: float,
    G23: float,
    nu12: float,
    nu23: float,
    axis: ArrayLike,
    transverse: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Transversely isotropic elasticity matrix in Voigt form, rotated to the global frame.

    In the material frame (1 = fibre axis, 2 and 3 transverse) the compliance is
    ``S11 = 1/E1``, ``S22 = S33 = 1/E2``, ``S12 = S13 = -nu12/E1``, ``S23 = -nu23/E2``,
    ``S44 = 1/G23``, ``S55 = S66 = 1/G12`` (e.g. Jones 1999, *Mechanics of Composite
    Materials*, 2nd ed., ch. 2); it is inverted and the stiffness tensor is rotated with
    ``C_ijkl = Q_ia Q_jb Q_kc Q_ld C'_abcd``.

    Parameters
    ----------
    E1, E2 : float
        Young's moduli along and across the fibre axis, MPa.
    G12, G23 : float
        Shear moduli in a plane containing the axis and in the transverse plane, MPa.
        Transverse isotropy requires ``G23 = E2 / (2 (1 + nu23))``; it is checked to 1e-6
        relative, because otherwise the result would depend on the arbitrary transverse basis.
    nu12, nu23 : float
        Poisson's ratios: ``nu12 = -eps2 / eps1`` under stress along the axis, ``nu23`` in
        the transverse plane.
    axis : array_like, shape (3,)
        Fibre (symmetry) axis in global coordinates; normalised here.
    transverse : array_like, shape (3,), optional
        Direction used for the material 2-axis (its component along ``axis`` is removed).
        The result does not depend on it; it exists so that this can be tested.

    Returns
    -------
    C : ndarray, shape (6, 6)
        Global-frame stiffness, Voigt order (xx, yy, zz, yz, xz, xy), engineering shear, MPa.
    """
    for name, value in (("E1", E1), ("E2", E2), ("G12", G12), ("G23", G23)):
        if not value > 0.0:
            raise ValueError(f"{name} = {value!r}: expected a modulus > 0 MPa")
    G23_iso = E2 / (2.0 * (1.0 + nu23))
    if not np.isclose(G23, G23_iso, rtol=1e-6, atol=0.0):
        raise ValueError(
            f"G23 = {G23!r}: transverse isotropy requires G23 = E2 / (2 (1 + nu23)) = {G23_iso!r}"
        )
    S = np.zeros((6, 6))
    S[0, 0] = 1.0 / E1
    S[1, 1] = S[2, 2] = 1.0 / E2
    S[0, 1] = S[1, 0] = S[0, 2] = S[2, 0] = -nu12 / E1
    S[1, 2] = S[2, 1] = -nu23 / E2
    S[3, 3] = 1.0 / G23
    S[4, 4] = S[5, 5] = 1.0 / G12
    if not np.all(np.linalg.eigvalsh(S) > 0.0):
        raise ValueError(
            f"E1={E1!r}, E2={E2!r}, nu12={nu12!r}, nu23={nu23!r}: "
            "expected a positive-definite compliance (|nu23| < 1, nu12^2 < E1 (1 - nu23) / (2 E2))"
        )
    C_mat = np.linalg.inv(S)
    C_mat = 0.5 * (C_mat + C_mat.T)
    Q = _material_basis(axis, transverse)
    T = np.einsum("ia,jb,kc,ld,abcd->ijkl", Q, Q, Q, Q, _tensor_from_voigt(C_mat), optimize=True)
    C = _voigt_from_tensor(T)
    return 0.5 * (C + C.T)


# --------------------------------------------------------------------------- elements


def _hex_gauss() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """2x2x2 Gauss rule (unit weights): shape functions (8 q, 8 a) and derivatives (8, 8, 3)."""
    g = 1.0 / np.sqrt(3.0)
    pts = HEX_NATURAL_COORDS * g  # same sign pattern as the nodes, (8, 3)
    xi = HEX_NATURAL_COORDS  # (8 a, 3)
    f = 1.0 + pts[:, None, :] * xi[None, :, :]  # (q, a, 3): factors (1 + xi_a xi)
    N = 0.125 * f.prod(axis=2)
    dN = np.empty((8, 8, 3))
    for d in range(3):
        others = [k for k in range(3) if k != d]
        dN[:, :, d] = 0.125 * xi[None, :, d] * f[:, :, others[0]] * f[:, :, others[1]]
    return N, dN


_HEX_N, _HEX_DN = _hex_gauss()


def _det_inv3(J: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Determinant and inverse of a stack (..., 3, 3) by cofactors (faster than LAPACK per 3x3)."""
    cof = np.empty_like(J)
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            cof[..., i, j] = J[..., i1, j1] * J[..., i2, j2] - J[..., i1, j2] * J[..., i2, j1]
    det = np.einsum("...j,...j->...", J[..., 0, :], cof[..., 0, :])
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate elements are reported later
        return det, np.swapaxes(cof, -1, -2) / det[..., None, None]


def _quadrature(
    cell_type: str, X: NDArray[np.float64], first: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Shape functions, physical gradients and weights at the quadrature points.

    Parameters
    ----------
    cell_type : {"tetra", "hexahedron"}
    X : ndarray, shape (n_elem, n_en, 3)
        Element node coordinates, mm.
    first : int
        Index of the first element of ``X`` in its block, for error messages.

    Returns
    -------
    N : ndarray, shape (n_q, n_en)
    grad : ndarray, shape (n_elem, n_q, n_en, 3)
        dN_a/dx, 1/mm.
    wdet : ndarray, shape (n_elem, n_q)
        Quadrature weight times Jacobian determinant, mm^3 (sums to the element volume).
    """
    if cell_type == "tetra":
        N = np.full((1, 4), 0.25)
        dN = _TET_DN[None]  # (1, 4, 3)
        weight = 1.0 / 6.0
    else:
        N, dN, weight = _HEX_N, _HEX_DN, 1.0
    # J_ij = dx_i / dxi_j, (n_elem, n_q, 3, 3)
    J = np.tensordot(X, dN, axes=([1], [1])).transpose(0, 2, 1, 3)
    det, J_inv = _det_inv3(J)
    bad = np.flatnonzero((det <= 0.0).any(axis=1))
    if bad.size:
        raise ValueError(
            f"{cell_type} element {first + bad[0]} (and {bad.size - 1} more in this chunk) has a "
            f"non-positive Jacobian determinant {det[bad[0]].min()!r}: expected VTK node order "
            "and positive volume"
        )
    grad = dN[None] @ J_inv  # dN_a/dx_i = dN_a/dxi_j (J^-1)_ji, (n_elem, n_q, n_en, 3)
    return N, grad, weight * det


def _b_matrix(grad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Small-strain operator: grad (..., n_en, 3) -> B (..., 6, 3 n_en), eps = B @ u_e."""
    lead, n_en = grad.shape[:-2], grad.shape[-2]
    gx, gy, gz = np.ascontiguousarray(np.moveaxis(grad, -1, 0))  # contiguous reads are faster
    B = np.zeros(lead + (6, n_en, 3))
    B[..., 0, :, 0] = gx
    B[..., 1, :, 1] = gy
    B[..., 2, :, 2] = gz
    B[..., 3, :, 1] = gz  # gamma_yz = du_y/dz + du_z/dy
    B[..., 3, :, 2] = gy
    B[..., 4, :, 0] = gz  # gamma_xz
    B[..., 4, :, 2] = gx
    B[..., 5, :, 0] = gy  # gamma_xy
    B[..., 5, :, 1] = gx
    return B.reshape(lead + (6, 3 * n_en))


def _strain_operator(
    cell_type: str, X: NDArray[np.float64], first: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Strain operator at each quadrature point (B-bar for hexahedra).

    Returns
    -------
    N : ndarray, shape (n_q, n_en)
    B : ndarray, shape (n_elem, n_q, 6, 3 n_en)
    wdet : ndarray, shape (n_elem, n_q), mm^3
    """
    N, grad, wdet = _quadrature(cell_type, X, first)
    B = _b_matrix(grad)
    if cell_type == "hexahedron":
        # Hughes (1980): B_bar = B + (1/3) m (b_bar - b)^T, m = (1,1,1,0,0,0),
        # b = divergence row, b_bar its volume average over the element.
        b = grad.reshape(grad.shape[0], grad.shape[1], -1)  # (n_elem, n_q, 24), 3 a + c order
        b_bar = np.einsum("eq,eqk->ek", wdet, b) / wdet.sum(axis=1)[:, None]
        B[:, :, :3, :] += ((b_bar[:, None, :] - b) / 3.0)[:, :, None, :]
    return N, B, wdet


def _check_block(
    nodes: NDArray[np.float64], cell_type: str, conn: ArrayLike, where: str
) -> NDArray[np.int64]:
    if cell_type not in NODES_PER_CELL:
        raise ValueError(
            f"{where}: cell_type = {cell_type!r}: expected one of {list(NODES_PER_CELL)}"
        )
    conn = np.asarray(conn)
    n_en = NODES_PER_CELL[cell_type]
    if conn.ndim != 2 or conn.shape[1] != n_en or not np.issubdtype(conn.dtype, np.integer):
        raise ValueError(
            f"{where}: conn has shape {conn.shape} and dtype {conn.dtype}: expected an integer "
            f"(n_elem, {n_en}) array for {cell_type!r}"
        )
    if conn.size and (conn.min() < 0 or conn.max() >= nodes.shape[0]):
        raise ValueError(f"{where}: conn refers to nodes outside [0, {nodes.shape[0]})")
    return conn.astype(np.int64, copy=False)


def _check_C(C: ArrayLike, n_elem: int, where: str) -> NDArray[np.float64]:
    C = np.asarray(C, dtype=float)
    if C.shape not in ((6, 6), (n_elem, 6, 6)):
        raise ValueError(f"{where}: C has shape {C.shape}: expected (6, 6) or ({n_elem}, 6, 6)")
    atol = 1e-12 * np.abs(C).max(initial=0.0)
    if not np.allclose(C, np.swapaxes(C, -1, -2), rtol=1e-10, atol=atol):
        raise ValueError(f"{where}: C is not symmetric")
    return C


def _check_nodes(nodes: ArrayLike) -> NDArray[np.float64]:
    nodes = np.asarray(nodes, dtype=float)
    if nodes.ndim != 2 or nodes.shape[1] != 3:
        raise ValueError(f"nodes has shape {nodes.shape}: expected (n_nodes, 3)")
    return nodes


def _element_dofs(conn: NDArray[np.int64]) -> NDArray[np.int64]:
    """(n_elem, n_en) -> (n_elem, 3 n_en) global DOFs in 3 * node + component order."""
    return (3 * conn[:, :, None] + np.arange(3)).reshape(conn.shape[0], -1)


# --------------------------------------------------------------------------- assembly


def stiffness_matrix(nodes: ArrayLike, blocks: Sequence[Block]) -> sp.csr_matrix:
    """Assemble the global small-strain stiffness matrix.

    Parameters
    ----------
    nodes : array_like, shape (n_nodes, 3)
        Node coordinates, mm.
    blocks : sequence of (cell_type, conn, C)
        ``cell_type`` "tetra" or "hexahedron"; ``conn`` (n_elem, 4 or 8) node indices in VTK
        order; ``C`` (6, 6) or (n_elem, 6, 6) Voigt elasticity, MPa.

    Returns
    -------
    K : scipy.sparse.csr_matrix, shape (3 n_nodes, 3 n_nodes)
        N/mm; DOF ``3 * node + component``. Symmetric positive semidefinite, with the six
        rigid-body modes in its null space for an unsupported body.

    Notes
    -----
    Element matrices are formed in chunks of ``_CHUNK`` elements and summed into sparse form
    in groups of ``_GROUP``, so memory grows with the number of non-zeros. 1e5 hexahedra
    (25e6 non-zeros) took about 4 s on two CPU cores, 1e5 tetrahedra about 0.5 s.
    """
    nodes = _check_nodes(nodes)
    n_dof = 3 * nodes.shape[0]
    index = np.int32 if n_dof < 2**31 else np.int64
    rows, cols, vals = [], [], []
    for i, (cell_type, conn, C) in enumerate(blocks):
        where = f"blocks[{i}]"
        conn = _check_block(nodes, cell_type, conn, where)
        C = _check_C(C, conn.shape[0], where)
        for g in range(0, conn.shape[0], _GROUP):
            c = conn[g : g + _GROUP]
            Ke = _element_stiffness(nodes, cell_type, c, C, g)  # (e, k, k)
            k = Ke.shape[-1]
            dofs = _element_dofs(c).astype(index)
            # sum duplicates group by group so memory scales with nnz, not with 576 n_elem
            Kg = sp.coo_matrix(
                (Ke.ravel(), (np.repeat(dofs, k, axis=1).ravel(), np.tile(dofs, (1, k)).ravel())),
                shape=(n_dof, n_dof),
            ).tocsr().tocoo()
            rows.append(Kg.row)
            cols.append(Kg.col)
            vals.append(Kg.data)
    if not rows:
        return sp.csr_matrix((n_dof, n_dof))
    return sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_dof, n_dof)
    ).tocsr()


def _element_stiffness(
    nodes: NDArray[np.float64],
    cell_type: str,
    conn: NDArray[np.int64],
    C: NDArray[np.float64],
    first: int,
) -> NDArray[np.float64]:
    """Element stiffness matrices ``K_e = sum_q w_q det J_q B_q^T C B_q``, N/mm.

    ``C`` is (6, 6) or the block's whole (n_elem_block, 6, 6) stack, indexed from ``first``.
    Returns an (n_elem, 3 n_en, 3 n_en) array.
    """
    k = 3 * NODES_PER_CELL[cell_type]
    Ke = np.empty((conn.shape[0], k, k))
    for s in range(0, conn.shape[0], _CHUNK):
        c = conn[s : s + _CHUNK]
        _, B, wdet = _strain_operator(cell_type, nodes[c], first + s)  # (e, q, 6, k), (e, q)
        Ce = C if C.ndim == 2 else C[first + s : first + s + c.shape[0], None]
        CB = (Ce @ B) * wdet[:, :, None, None]
        # sum over q as one batched product of the q-stacked (6 n_q, k) operators
        Ke[s : s + c.shape[0]] = np.swapaxes(B.reshape(c.shape[0], -1, k), 1, 2) @ CB.reshape(
            c.shape[0], -1, k
        )
    return Ke


def solve_linear(
    K: sp.spmatrix,
    f: ArrayLike,
    fixed_dofs: ArrayLike,
    fixed_values: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Solve ``K u = f`` with prescribed displacements by partitioning.

    With free set F and prescribed set P, ``K_FF u_F = f_F - K_FP u_P`` is solved by a sparse
    LU factorisation (SuperLU via :func:`scipy.sparse.linalg.splu`).

    Parameters
    ----------
    K : sparse matrix, shape (3 n_nodes, 3 n_nodes)
        Stiffness, N/mm.
    f : array_like, shape (n_nodes, 3)
        External nodal forces, N. Entries at prescribed DOFs are ignored by the solve.
    fixed_dofs : array_like of int, shape (n_fixed,)
        Prescribed DOFs ``3 * node + component``, without repeats.
    fixed_values : array_like, shape (n_fixed,) or scalar, optional
        Prescribed displacements, mm; zero by default.

    Returns
    -------
    u : ndarray, shape (n_nodes, 3)
        Displacements, mm. Use :func:`reactions` for the support forces.

    Raises
    ------
    RuntimeError
        When ``K_FF`` is singular to working precision (smallest LU pivot below 1e-12 of the
        largest), e.g. when rigid-body modes are not removed.
    """
    n_dof = K.shape[0]
    f = np.asarray(f, dtype=float).reshape(-1)
    if f.size != n_dof:
        raise ValueError(f"f has {f.size} entries: expected (n_nodes, 3) with 3 n_nodes = {n_dof}")
    fixed = np.asarray(fixed_dofs, dtype=np.int64).reshape(-1)
    if fixed.size and (fixed.min() < 0 or fixed.max() >= n_dof):
        raise ValueError(f"fixed_dofs must lie in [0, {n_dof})")
    if np.unique(fixed).size != fixed.size:
        raise ValueError("fixed_dofs contains repeated DOFs: expected each DOF at most once")
    values = np.zeros(fixed.size) if fixed_values is None else np.asarray(fixed_values, float)
    values = np.broadcast_to(values, fixed.shape).astype(float)
    is_free = np.ones(n_dof, dtype=bool)
    is_free[fixed] = False
    free = np.flatnonzero(is_free)
    K = sp.csr_matrix(K)
    K_F = K[free]
    u = np.zeros(n_dof)
    u[fixed] = values
    if free.size:
        rhs = f[free] - K_F[:, fixed] @ values
        lu = spla.splu(sp.csc_matrix(K_F[:, free]))
        pivots = np.abs(lu.U.diagonal())
        # SuperLU raises only on an exactly zero pivot; a free body leaves pivots ~1e-16 of the
        # largest, while even nu = 0.4999 slender meshes stay above 1e-7 (measured).
        if pivots.min() < _SINGULAR_PIVOT_RATIO * pivots.max():
            raise RuntimeError(
                f"K_FF is singular to working precision (pivot ratio "
                f"{pivots.min() / pivots.max():.1e}): are all rigid-body modes constrained?"
            )
        u[free] = lu.solve(rhs)
    return u.reshape(-1, 3)


def reactions(K: sp.spmatrix, u: ArrayLike, f: ArrayLike) -> NDArray[np.float64]:
    """Nodal reaction forces ``r = K u - f``.

    Parameters
    ----------
    K : sparse matrix, shape (3 n_nodes, 3 n_nodes)
        Stiffness, N/mm.
    u : array_like, shape (n_nodes, 3)
        Displacements, mm (e.g. from :func:`solve_linear`).
    f : array_like, shape (n_nodes, 3)
        External nodal forces, N.

    Returns
    -------
    r : ndarray, shape (n_nodes, 3)
        N. At prescribed DOFs, the force the supports apply; at free DOFs the equilibrium
        residual, which is round-off after :func:`solve_linear`.
    """
    u = np.asarray(u, dtype=float).reshape(-1)
    f = np.asarray(f, dtype=float).reshape(-1)
    return (K @ u - f).reshape(-1, 3)


# --------------------------------------------------------------------------- recovery


def element_stress(
    nodes: ArrayLike, blocks: Sequence[Block], u: ArrayLike
) -> list[NDArray[np.float64]]:
    """Cauchy stress per element, averaged over its quadrature points.

    Parameters
    ----------
    nodes : array_like, shape (n_nodes, 3)
        Node coordinates, mm.
    blocks : sequence of (cell_type, conn, C)
        As for :func:`stiffness_matrix`.
    u : array_like, shape (n_nodes, 3)
        Displacements, mm.

    Returns
    -------
    stress : list of ndarray, each shape (n_elem, 6)
        One per block, Voigt order (xx, yy, zz, yz, xz, xy), MPa. Tetrahedra: the constant
        element stress. Hexahedra: arithmetic mean of ``C B_bar u_e`` over the 8 Gauss points
        (equal to the volume average for parallelepipeds).
    """
    nodes = _check_nodes(nodes)
    u = np.asarray(u, dtype=float).reshape(nodes.shape)
    out = []
    for i, (cell_type, conn, C) in enumerate(blocks):
        where = f"blocks[{i}]"
        conn = _check_block(nodes, cell_type, conn, where)
        C = _check_C(C, conn.shape[0], where)
        parts = []
        for s in range(0, conn.shape[0], _CHUNK):
            c = conn[s : s + _CHUNK]
            _, B, _ = _strain_operator(cell_type, nodes[c], s)
            eps = B @ u[c].reshape(c.shape[0], 1, -1, 1)  # (e, q, 6, 1)
            Ce = C if C.ndim == 2 else C[s : s + _CHUNK, None]
            parts.append((Ce @ eps)[..., 0].mean(axis=1))
        out.append(np.concatenate(parts) if parts else np.zeros((0, 6)))
    return out


def lumped_mass(
    nodes: ArrayLike, blocks_with_density: Sequence[tuple[Any, ...]]
) -> NDArray[np.float64]:
    """Row-sum lumped mass per node.

    Node ``a`` of element ``e`` receives ``int_e rho N_a dV``: ``rho V / 4`` for a tetrahedron,
    the 2x2x2 Gauss integral for a hexahedron (``rho V / 8`` for a parallelepiped).

    Parameters
    ----------
    nodes : array_like, shape (n_nodes, 3)
        Node coordinates, mm.
    blocks_with_density : sequence of (cell_type, conn, rho)
        ``rho`` a scalar or (n_elem,) density in tonne/mm^3. Items between ``conn`` and the last
        one are ignored, so ``(cell_type, conn, C, rho)`` works as well.

    Returns
    -------
    m : ndarray, shape (n_nodes,)
        Nodal mass, tonne (apply it to each of the node's three DOFs).
    """
    nodes = _check_nodes(nodes)
    m = np.zeros(nodes.shape[0])
    for i, block in enumerate(blocks_with_density):
        cell_type, conn, rho = block[0], block[1], block[-1]
        conn = _check_block(nodes, cell_type, conn, f"blocks_with_density[{i}]")
        rho = np.broadcast_to(np.asarray(rho, dtype=float), (conn.shape[0],))
        for s in range(0, conn.shape[0], _CHUNK):
            c = conn[s : s + _CHUNK]
            N, _, wdet = _quadrature(cell_type, nodes[c], s)
            me = rho[s : s + _CHUNK, None] * (wdet @ N)  # (e, n_en)
            m += np.bincount(c.ravel(), weights=me.ravel(), minlength=nodes.shape[0])
    return m


# --------------------------------------------------------------------------- analytic


def timoshenko_cantilever_tip_deflection(
    P: float, L: float, E: float, nu: float, b: float, h: float, shear_coefficient: float | None = None
) -> float:
    """Tip deflection of an end-loaded rectangular cantilever, Timoshenko beam theory.

    ``delta = P L^3 / (3 E I) + P L / (k_s G A)`` with ``I = b h^3 / 12`` (bending about
    the axis parallel to ``b``, load along ``h``), ``A = b h``, ``G = E / (2 (1 + nu))``
    (Timoshenko 1921, Phil. Mag. 41, 744-746: Euler-Bernoulli bending plus the deflection of
    a uniform shear strain). The default shear coefficient for a rectangle is Cowper's
    ``k_s = 10 (1 + nu) / (12 + 11 nu)`` (Cowper 1966, "The shear coefficient in
    Timoshenko's beam theory", J. Appl. Mech. 33, 335-340).

    Parameters
    ----------
    P : float
        Transverse tip force, N.
    L : float
        Length, mm.
    E : float
        Young's modulus, MPa.
    nu : float
        Poisson's ratio.
    b, h : float
        Width and height (along the load) of the section, mm.
    shear_coefficient : float, optional
        Shear coefficient; Cowper's value for a rectangle by default.

    Returns
    -------
    delta : float
        Tip deflection along ``P``, mm.
    """
    if shear_coefficient is None:
        shear_coefficient = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu)
    G = E / (2.0 * (1.0 + nu))
    inertia = b * h**3 / 12.0  # I, the second moment of area
    return P * L**3 / (3.0 * E * inertia) + P * L / (shear_coefficient * G * b * h)
