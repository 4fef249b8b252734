"""Trilinear hexahedron (H8), 2x2x2 Gauss points, F-bar with the mean dilatation, total Lagrangian.

F-bar (de Souza Neto et al. 1996, Int. J. Solids Struct. 33:3277) replaces the deformation
gradient at each Gauss point by Fbar = (Jbar/J)^(1/3) F, so the volumetric response is that of
one value per element and the element does not lock as nu -> 0.5, while the deviatoric part keeps
full integration (no hourglass modes); it works with any material law. Jbar is the element's mean
dilatation, Jbar = (1/V) sum_g w_g J_g (Nagtegaal et al. 1974), not J at the centre: with the
centre value the element fails the patch test on distorted meshes. The consistent nodal force,
from P(Fbar) : dFbar, with alpha = (Jbar/J)^(1/3) and grad N_a = J_ref^-T dN_a/dxi, is
f_a = sum_g w_g [alpha P grad N_a - (alpha/3)(P:F) F^-T grad N_a]
      + [sum_g w_g (alpha/3)(P:F)] / (V Jbar) * sum_h w_h J_h F_h^-T grad N_a(h).
At small strain this is the mean-dilatation B-bar element of Hughes (1980).
"""



import functools

import numpy as np
import taichi as ti

from .launch import kernel
from ..materials.ti_math import inv_cbrt
from .element_funcs import fibre_of, param_vector
from .types import INT_2D, MAT3, MAT3_2D, REAL, REAL_2D, VEC3

# one thread's force-kernel time per element, float64 (tiknee.solver.launch): twice the two-thread
# time of scenarios/bench_elements.py at 1e4 elements (1.0 us, neo-Hookean)
NS_PER_ELEMENT = 2000
NODES = 8
DEVICE_FIELDS = ("Jinv", "wdet", "dn")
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


# dN/dxi at the Gauss points, uploaded once per group (row 8 g + a).
DN_GAUSS = [shape_gradient(g).tolist() for g in GAUSS]  # [8][8][3]


def reference_data(nodes: np.ndarray, conn: np.ndarray) -> dict[str, np.ndarray]:
    """Jinv (n_elem, 8, 3, 3), wdet (n_elem, 8) mm^3, vol, node_volume, length, dn.

    dn (64, 3) holds dN_a/dxi at Gauss point g in row 8 g + a (the same for every element).

    J_g = sum_a X_a (x) dN_a/dxi at Gauss point g (unit weights); node_volume (n_elem, 8) is the
    row-sum lumping integral of N_a; length = V / A_max (largest face) for the stable time step.
    """
    X = nodes[conn]  # (n_elem, 8, 3)
    dN = np.array(DN_GAUSS)  # (8 gp, 8 nodes, 3)
    J = np.einsum("eai,gaj->egij", X, dN)
    detJ = np.linalg.det(J)
    N = shape(GAUSS)  # (8 gp, 8 nodes)
    vol = detJ.sum(axis=1)
    face_area = []
    for f in FACES:
        d1 = X[:, f[2]] - X[:, f[0]]
        d2 = X[:, f[3]] - X[:, f[1]]
        face_area.append(0.5 * np.linalg.norm(np.cross(d1, d2), axis=1))
    return {"Jinv": np.linalg.inv(J), "wdet": detJ, "vol": vol,
            "dn": dN.reshape(64, 3),
            "node_volume": np.einsum("eg,ga->ea", detJ, N),
            "length": vol / np.max(face_area, axis=0)}


@functools.cache
def kernels_for(material_cls):
    """(forces, energies, stresses) kernels of H8 F-bar elements of a material class, compiled once per
    process. The element's stress is the deformed-volume average of the Gauss points' Cauchy
    stresses of Fbar (whose determinant is Jbar at every point, so the weights are w_g)."""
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

    @ti.func
    def mean_dilatation(Ut, Jinv: ti.template(), wdet: ti.template(), dn: ti.template(), e):
        vol = 0.0
        vj = 0.0
        for gp in range(8):
            F = ti.Matrix.identity(float, 3) + (Ut @ gauss_gradients(dn, gp)) @ Jinv[e, gp]
            vol += wdet[e, gp]
            vj += wdet[e, gp] * F.determinant()
        return vj / vol, vol

    @kernel
    def forces(conn: INT_2D, Jinv: MAT3_2D, wdet: REAL_2D, dn: VEC3, params: REAL, fibre: VEC3, u: VEC3,
               slot: VEC3, off: ti.i32, serial: ti.template()):
        ti.loop_config(serialize=serial)  # small groups on one thread (tiknee.solver.launch)
        for e in range(conn.shape[0]):
            p = param_vector(params, n_par)
            a_fib = fibre_of(fibre, e, fib)
            Ut = nodal_u(conn, u, e).transpose()  # (3, 8)
            Jbar, vol = mean_dilatation(Ut, Jinv, wdet, dn, e)
            fm = ti.Matrix.zero(float, 3, 8)  # nodal forces as columns
            bm = ti.Matrix.zero(float, 3, 8)  # sum_h w_h J_h F_h^-T grad N_a(h)
            s = 0.0
            for gp in range(8):
                D = gauss_gradients(dn, gp)
                Ji = Jinv[e, gp]
                F = ti.Matrix.identity(float, 3) + (Ut @ D) @ Ji
                J = F.determinant()
                alpha = inv_cbrt(J / Jbar)  # (Jbar / J)^(1/3)
                P = pk1(alpha * F, a_fib, p)
                PF = (P * F).sum()
                FinvT = F.inverse().transpose()
                w = wdet[e, gp]
                fm += (w * (alpha * P - (alpha / 3.0) * PF * FinvT) @ Ji.transpose()) @ D.transpose()
                bm += (w * J * FinvT @ Ji.transpose()) @ D.transpose()
                s += w * alpha / 3.0 * PF
            fm += (s / (vol * Jbar)) * bm
            base = off + 8 * e
            for a in ti.static(range(8)):
                slot[base + a] = ti.Vector([fm[0, a], fm[1, a], fm[2, a]])

    @kernel
    def energies(conn: INT_2D, Jinv: MAT3_2D, wdet: REAL_2D, dn: VEC3, params: REAL, fibre: VEC3, u: VEC3,
                 out: REAL, out_J: REAL):
        for e in range(conn.shape[0]):
            p = param_vector(params, n_par)
            a_fib = fibre_of(fibre, e, fib)
            Ut = nodal_u(conn, u, e).transpose()
            Jbar, _ = mean_dilatation(Ut, Jinv, wdet, dn, e)
            w = 0.0
            for gp in range(8):
                F = ti.Matrix.identity(float, 3) + (Ut @ gauss_gradients(dn, gp)) @ Jinv[e, gp]
                w += wdet[e, gp] * energy(inv_cbrt(F.determinant() / Jbar) * F, a_fib, p)
            out[e] = w
            out_J[e] = Jbar

    @kernel
    def stresses(conn: INT_2D, Jinv: MAT3_2D, wdet: REAL_2D, dn: VEC3, params: REAL, fibre: VEC3, u: VEC3,
                 out: MAT3, out_fibre: REAL, out_w: REAL):
        for e in range(conn.shape[0]):
            p = param_vector(params, n_par)
            a0 = fibre_of(fibre, e, fib)
            Ut = nodal_u(conn, u, e).transpose()
            Jbar, vol = mean_dilatation(Ut, Jinv, wdet, dn, e)
            sigma = ti.Matrix.zero(float, 3, 3)
            s_f = 0.0
            w = 0.0
            for gp in range(8):
                F = ti.Matrix.identity(float, 3) + (Ut @ gauss_gradients(dn, gp)) @ Jinv[e, gp]
                Fb = inv_cbrt(F.determinant() / Jbar) * F
                sg = pk1(Fb, a0, p) @ Fb.transpose() / Jbar
                n = Fb @ a0
                sigma += wdet[e, gp] * sg
                s_f += wdet[e, gp] * n.dot(sg @ n) / n.dot(n)
                w += wdet[e, gp] * energy(Fb, a0, p)
            out[e] = sigma / vol
            out_fibre[e] = s_f / vol
            out_w[e] = w / vol

    return forces, energies, stresses


__all__ = ["NODES", "reference_data", "kernels_for", "shape", "shape_gradient"]
