"""Trilinear hexahedron (H8), 2x2x2 Gauss points, F-bar, total Lagrangian.

F-bar (de Souza Neto et al. 1996, Int. J. Solids Struct. 33:3277) replaces the deformation
gradient at each Gauss point by Fbar = (J0/J)^(1/3) F, with J0 = det F at the element centre,
so the volumetric response is that of one point and the element does not lock as nu -> 0.5,
while the deviatoric part keeps full integration (no hourglass modes). It works with any
material law. The consistent nodal force follows from P(Fbar) : dFbar:
f_a = sum_g w_g detJ_g [ alpha P grad N_a + (alpha/3)(P:F)(F0^-T grad0 N_a - F^-T grad N_a) ],
alpha = (J0/J)^(1/3), grad N_a = J^-T dN_a/dxi (reference gradients). At small strain this is
the B-bar element of Hughes (1980).
"""



import functools

import numpy as np
import taichi as ti

from .element_funcs import fibre_of, param_vector
from .types import INT_2D, MAT3, MAT3_2D, REAL, REAL_2D, VEC3

NODES = 8
DEVICE_FIELDS = ("Jinv", "wdet", "J0inv", "dn")
CORNERS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                    [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float)
GAUSS = CORNERS / np.sqrt(3.0)
FACES = ((0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))


def shape(xi: np.ndarray) -> np.ndarray:
    """Shape functions N (..., 8) at natural coordinates xi (..., 3)."""
    return np.prod(1.0 + xi[..., None, :] * CORNERS, axis=-1) / 8.0


def shape_gradient(xi: np.ndarray) -> np.ndarray:
    """Natural derivatives dN/dxi (..., 8, 3) at xi (..., 3)."""
    t = 1.0 + xi[..., None, :] * CORNERS  # (..., 8, 3)
    out = np.empty(t.shape)
    for k in range(3):
        others = [j for j in range(3) if j != k]
        out[..., k] = CORNERS[:, k] * t[..., others[0]] * t[..., others[1]] / 8.0
    return out


# Compile-time constants for the kernels: dN/dxi at the Gauss points and at the centre.
DN_GAUSS = [shape_gradient(g).tolist() for g in GAUSS]  # [8][8][3]
DN_CENTRE = shape_gradient(np.zeros(3)).tolist()  # [8][3]


def reference_data(nodes: np.ndarray, conn: np.ndarray) -> dict[str, np.ndarray]:
    """Jinv (n_elem, 8, 3, 3), wdet (n_elem, 8) mm^3, J0inv (n_elem, 3, 3), vol, node_volume, length, dn.

    dn (64, 3) holds dN_a/dxi at Gauss point g in row 8 g + a (the same for every element).

    J_g = sum_a X_a (x) dN_a/dxi at Gauss point g (unit weights); node_volume (n_elem, 8) is the
    row-sum lumping integral of N_a; length = V / A_max (largest face) for the stable time step.
    """
    X = nodes[conn]  # (n_elem, 8, 3)
    dN = np.array(DN_GAUSS)  # (8 gp, 8 nodes, 3)
    J = np.einsum("eai,gaj->egij", X, dN)
    detJ = np.linalg.det(J)
    J0 = np.einsum("eai,aj->eij", X, np.array(DN_CENTRE))
    N = shape(GAUSS)  # (8 gp, 8 nodes)
    vol = detJ.sum(axis=1)
    face_area = []
    for f in FACES:
        d1 = X[:, f[2]] - X[:, f[0]]
        d2 = X[:, f[3]] - X[:, f[1]]
        face_area.append(0.5 * np.linalg.norm(np.cross(d1, d2), axis=1))
    return {"Jinv": np.linalg.inv(J), "wdet": detJ, "J0inv": np.linalg.inv(J0), "vol": vol,
            "dn": dN.reshape(64, 3),
            "node_volume": np.einsum("eg,ga->ea", detJ, N),
            "length": vol / np.max(face_area, axis=0)}


@functools.cache
def kernels_for(material_cls):
    """(forces, energies) kernels of H8 F-bar elements of a material class, compiled once per process."""
    pk1, energy = material_cls.ti_pk1, material_cls.ti_energy
    fib, n_par = material_cls.needs_fibre, material_cls.n_params

    @ti.func
    def nodal_u(conn: ti.template(), u: ti.template(), e):
        # (8, 3): element nodal displacements, row a = node a
        return ti.Matrix.rows([u[conn[e, a]] for a in ti.static(range(8))])

    @ti.func
    def gauss_gradients(dn: ti.template(), gp):
        # (8, 3): dN_a/dxi at Gauss point gp
        return ti.Matrix.rows([dn[gp * 8 + a] for a in ti.static(range(8))])

    @ti.kernel
    def forces(conn: INT_2D, Jinv: MAT3_2D, wdet: REAL_2D, J0inv: MAT3, dn: VEC3, params: REAL, fibre: VEC3,
               u: VEC3, slot: VEC3, off: ti.i32):
        for e in range(conn.shape[0]):
            p = param_vector(params, n_par)
            a_fib = fibre_of(fibre, e, fib)
            Ut = nodal_u(conn, u, e).transpose()  # (3, 8)
            I = ti.Matrix.identity(float, 3)
            D0 = ti.Matrix(DN_CENTRE)
            F0 = I + (Ut @ D0) @ J0inv[e]
            J0 = F0.determinant()
            fm = ti.Matrix.zero(float, 3, 8)  # nodal forces as columns
            s = 0.0
            for gp in range(8):
                D = gauss_gradients(dn, gp)
                Ji = Jinv[e, gp]
                F = I + (Ut @ D) @ Ji
                alpha = ti.pow(J0 / F.determinant(), 1.0 / 3.0)
                P = pk1(alpha * F, a_fib, p)
                PF = (P * F).sum()
                G = alpha * P - (alpha / 3.0) * PF * F.inverse().transpose()
                fm += (wdet[e, gp] * G @ Ji.transpose()) @ D.transpose()
                s += wdet[e, gp] * alpha / 3.0 * PF
            fm += (s * F0.inverse().transpose() @ J0inv[e].transpose()) @ D0.transpose()
            base = off + 8 * e
            for a in ti.static(range(8)):
                slot[base + a] = ti.Vector([fm[0, a], fm[1, a], fm[2, a]])

    @ti.kernel
    def energies(conn: INT_2D, Jinv: MAT3_2D, wdet: REAL_2D, J0inv: MAT3, dn: VEC3, params: REAL,
                 fibre: VEC3, u: VEC3, out: REAL, out_J: REAL):
        for e in range(conn.shape[0]):
            p = param_vector(params, n_par)
            a_fib = fibre_of(fibre, e, fib)
            Ut = nodal_u(conn, u, e).transpose()
            I = ti.Matrix.identity(float, 3)
            J0 = (I + (Ut @ ti.Matrix(DN_CENTRE)) @ J0inv[e]).determinant()
            w = 0.0
            for gp in range(8):
                F = I + (Ut @ gauss_gradients(dn, gp)) @ Jinv[e, gp]
                w += wdet[e, gp] * energy(ti.pow(J0 / F.determinant(), 1.0 / 3.0) * F, a_fib, p)
            out[e] = w
            out_J[e] = J0

    return forces, energies


__all__ = ["NODES", "reference_data", "kernels_for", "shape", "shape_gradient"]
