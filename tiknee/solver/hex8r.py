"""Uniform-strain hexahedron (H8R), one point, stiffness hourglass control, total Lagrangian.

The uniform-strain element of Flanagan & Belytschko (1981, Int. J. Numer. Meth. Eng. 17:679),
written in the total Lagrangian (TLED) form of Joldes, Wittek & Miller ("An efficient hourglass
control implementation for the uniform strain hexahedron using the Total Lagrangian formulation",
Commun. Numer. Meth. Eng. 24:1315, 2008), in which everything geometric is computed once on the
reference configuration:

- B_a = (1/V) int_V0 dN_a/dX dV, the *mean* (uniform-strain) gradients, integrated exactly by
  the 2x2x2 Gauss rule (each term of J^-1 det J dN/dxi is at most quadratic per natural
  coordinate). The mean gradient, not the centre-point gradient, is used because it satisfies
  sum_a V B_a (x) X_a = V I and sum_e V_e B_a^e = int grad N_a dV on *every* hexahedron, so a
  linear field gives F exact and zero interior residual on distorted meshes (the patch test);
  the centre-point gradient has neither property once the element is not a parallelepiped.
- F = I + H, H = sum_a u_a (x) B_a; uniform-strain forces f_a = V P(F) B_a.
- Hourglass shape vectors gamma_alpha = h_alpha - (h_alpha . X_i) B_i (Flanagan & Belytschko's
  gamma vectors), h = (xi eta, eta zeta, zeta xi, xi eta zeta) at the nodes; they
  are orthogonal to every linear field, so the patch test and rigid motions are unaffected.
  Hourglass generalised displacements q_alpha = sum_a gamma_alpha,a u_a = h_alpha . u - H (h_alpha . X),
  energy 0.5 k sum_alpha |q_alpha|^2 and forces f_a += k sum_alpha gamma_alpha,a q_alpha, with
  k = eta M V (B:B) / 8 (the stiffness form suggested by Flanagan & Belytschko, M the
  material's P-wave modulus, ``material.p_wave_modulus()``; eta = ``HOURGLASS_COEFFICIENT`` unless
  given). Because gamma annihilates linear fields, q of a rigidly rotated hourglass pattern is the
  rotated q, so the hourglass forces follow the body's rotation (the TL point of Joldes et al.).
  Only (h_alpha . X) (4 x 3) is stored per element: gamma is rebuilt from it and B in the kernel.

The hourglass modulus eta M is appended to the material's parameter vector
(:func:`kernel_params`), so a change of moduli between steps updates it with them.
"""

import functools

import numpy as np
import taichi as ti

from .launch import kernel
from .element_funcs import fibre_of, param_vector
from .hex8 import CORNERS, DN_GAUSS, GAUSS, shape
from .types import INT_2D, MAT3, REAL, REAL_2D, VEC3

# one thread's force-kernel time per element, float64 (tiknee.solver.launch): twice the two-thread
# time of scenarios/bench_elements.py at 1e4 elements (100 ns, neo-Hookean)
NS_PER_ELEMENT = 200
NODES = 8
DEVICE_FIELDS = ("B", "hx", "vol", "hg")
HOURGLASS_COEFFICIENT = 0.05
"""Default hourglass stiffness coefficient (Flanagan & Belytschko suggest 0.05-0.15)."""

# (4, 8) hourglass base vectors xi eta, eta zeta, zeta xi, xi eta zeta at the nodes (VTK order)
HOURGLASS = np.stack([CORNERS[:, 0] * CORNERS[:, 1], CORNERS[:, 1] * CORNERS[:, 2],
                      CORNERS[:, 2] * CORNERS[:, 0], CORNERS[:, 0] * CORNERS[:, 1] * CORNERS[:, 2]])
_HG = HOURGLASS.astype(int).tolist()  # Python ints, unrolled into the kernels


_DN = np.array(DN_GAUSS)  # (8 Gauss points, 8 nodes, 3): dN_a/dxi_j
_N_GAUSS = shape(GAUSS)  # (8 Gauss points, 8 nodes): N_a


def _jacobians(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """det J (n_elem, 8) and the adjugate det J J^-1 (n_elem, 8, 3, 3) at the Gauss points, for
    element nodes X (n_elem, 8, 3), with J_ij = dX_i/dxi_j.

    J's columns c_j = dX/dxi_j come from one matrix product over all elements; row j of the
    adjugate is c_(j+1) x c_(j+2), and det J = c_0 . (c_1 x c_2). No inverse and no division, so
    a degenerate element gives a zero determinant, not an error."""
    e = X.shape[0]
    J = (X.transpose(0, 2, 1).reshape(3 * e, 8) @ _DN.transpose(1, 0, 2).reshape(8, 24)).reshape(e, 3, 8, 3)
    c0, c1, c2 = (J[:, :, :, j].transpose(0, 2, 1) for j in range(3))  # (n_elem, 8, 3) each
    adj = np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=-2)  # (n_elem, 8, j, i)
    return np.einsum("egi,egi->eg", c0, adj[:, :, 0, :]), adj


def _mean_gradients(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """B (n_elem, 8, 3), V (n_elem,) and det J (n_elem, 8) of element nodes X (n_elem, 8, 3)."""
    det, adj = _jacobians(X)
    vol = det.sum(axis=1)
    # V B_a = sum_g det J_g J_g^-T dN_a/dxi = sum_(g, j) dN_a/dxi_j (g) adj_g[j, :]: one product over (g, j)
    B = _DN.transpose(1, 0, 2).reshape(8, 24) @ adj.reshape(X.shape[0], 24, 3)
    return B / vol[:, None, None], vol, det


def mean_gradients(nodes: np.ndarray, conn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact mean shape-function gradients B (n_elem, 8, 3) 1/mm and volumes V (n_elem,) mm^3.

    B_a = (1/V) int dN_a/dX dV by the 2x2x2 Gauss rule, which is exact for it on any hexahedron.
    """
    B, vol, _ = _mean_gradients(nodes[conn])
    return B, vol


def hourglass_vectors(X: np.ndarray, B: np.ndarray) -> np.ndarray:
    """gamma (n_elem, 4, 8) = h_alpha - (h_alpha . X_i) B_i for element nodes X (n_elem, 8, 3)."""
    hx = np.einsum("ka,eai->eki", HOURGLASS, X)  # (n_elem, 4, 3)
    return HOURGLASS[None] - np.einsum("eki,eai->eka", hx, B)


def reference_data(nodes: np.ndarray, conn: np.ndarray,
                   coefficient: float = HOURGLASS_COEFFICIENT) -> dict[str, np.ndarray]:
    """B (n_elem, 24) 1/mm, hx (n_elem, 12) mm, vol (n_elem,) mm^3, hg (n_elem,) mm, node_volume, length.

    B holds the mean gradients B_a (row-major a, i); hx the products h_alpha . X_i (alpha, i);
    hg = eta V (B:B) / 8, which times the P-wave modulus (MPa) is the hourglass stiffness (N/mm).
    node_volume (n_elem, 8) mm^3 is the row-sum lumping int N_a dV (V/8 for a parallelepiped).
    length (mm) is c times a conservative element step 2 / omega_e, with the bound
    omega_e^2 <= (M/rho) V (B:B) (1 + eta sum_alpha |gamma_alpha|^2 / 8) / min_a node_volume_a
    (uniform-strain part: |grad u|^2, (div u)^2 <= (B:B)|u|^2, as in Flanagan & Belytschko's
    8 c^2 B:B for V/8 nodal masses; hourglass part: lambda_max(Gamma Gamma^T) <= sum |gamma|^2).
    """
    if not coefficient >= 0.0:
        raise ValueError(f"hourglass coefficient = {coefficient!r}: expected >= 0")
    X = nodes[conn]
    B, vol, detJ = _mean_gradients(X)
    node_volume = detJ @ _N_GAUSS
    bb = np.einsum("eai,eai->e", B, B)
    gamma2 = np.einsum("eka,eka->e", *(2 * [hourglass_vectors(X, B)]))
    hx = np.einsum("ka,eai->eki", HOURGLASS, X)
    omega2_per_c2 = vol * bb * (1.0 + coefficient * gamma2 / 8.0) / node_volume.min(axis=1)
    return {"B": B.reshape(-1, 24), "hx": hx.reshape(-1, 12), "vol": vol, "hg": coefficient * vol * bb / 8.0,
            "node_volume": node_volume, "length": 2.0 / np.sqrt(omega2_per_c2)}


def kernel_params(material) -> np.ndarray:
    """The kernels' parameter vector: the material's parameters, then its P-wave modulus (MPa)."""
    return np.append(np.asarray(material.params(), dtype=float), float(material.p_wave_modulus()))


@functools.cache
def kernels_for(material_cls):
    """(forces, energies, stresses) kernels of H8R elements of a material class, compiled once per process.

    The stresses are those of the uniform strain; the hourglass forces are a stabilisation, not a
    stress, and are left out of them (their energy is in ``energies``)."""
    pk1, energy = material_cls.ti_pk1, material_cls.ti_energy
    fib, n_par = material_cls.needs_fibre, material_cls.n_params

    @ti.func
    def kinematics(conn: ti.template(), B: ti.template(), hx: ti.template(), u: ti.template(), e):
        # H (3, 3) = sum_a u_a (x) B_a; HX (3, 4) column alpha = h_alpha . X; q (3, 4) column alpha
        # = sum_a gamma_alpha,a u_a = h_alpha . u - H (h_alpha . X)
        H = ti.Matrix.zero(float, 3, 3)
        hu = ti.Matrix.zero(float, 3, 4)
        for a in ti.static(range(8)):
            ua = u[conn[e, a]]
            H += ua.outer_product(ti.Vector([B[e, 3 * a], B[e, 3 * a + 1], B[e, 3 * a + 2]]))
            for k in ti.static(range(4)):
                for j in ti.static(range(3)):
                    hu[j, k] += _HG[k][a] * ua[j]
        HX = ti.Matrix([[hx[e, 3 * k + i] for k in ti.static(range(4))] for i in ti.static(range(3))])
        return H, HX, hu - H @ HX

    @kernel
    def forces(conn: INT_2D, B: REAL_2D, hx: REAL_2D, vol: REAL, hg: REAL, params: REAL, fibre: VEC3, u: VEC3,
               slot: VEC3, off: ti.i32, serial: ti.template()):
        ti.loop_config(serialize=serial)  # small groups on one thread (tiknee.solver.launch)
        for e in range(conn.shape[0]):
            H, HX, q = kinematics(conn, B, hx, u, e)  # (3, 3), (3, 4), (3, 4)
            P = pk1(ti.Matrix.identity(float, 3) + H, fibre_of(fibre, e, fib), param_vector(params, n_par))
            k = hg[e] * params[n_par]  # N/mm
            # f_a = V P B_a + k sum_alpha gamma_alpha,a q_alpha, gamma_alpha,a = h_alpha,a - (h_alpha . X) B_a
            G = vol[e] * P - k * q @ HX.transpose()  # (3, 3)
            base = off + 8 * e
            for a in ti.static(range(8)):
                Ba = ti.Vector([B[e, 3 * a], B[e, 3 * a + 1], B[e, 3 * a + 2]])
                f = G @ Ba
                for kk in ti.static(range(4)):
                    f += (k * _HG[kk][a]) * ti.Vector([q[0, kk], q[1, kk], q[2, kk]])
                slot[base + a] = f

    @kernel
    def energies(conn: INT_2D, B: REAL_2D, hx: REAL_2D, vol: REAL, hg: REAL, params: REAL, fibre: VEC3, u: VEC3,
                 out: REAL, out_J: REAL):
        for e in range(conn.shape[0]):
            H, HX, q = kinematics(conn, B, hx, u, e)
            F = ti.Matrix.identity(float, 3) + H
            w = vol[e] * energy(F, fibre_of(fibre, e, fib), param_vector(params, n_par))
            out[e] = w + 0.5 * hg[e] * params[n_par] * (q * q).sum()  # with the hourglass energy
            out_J[e] = F.determinant()

    @kernel
    def stresses(conn: INT_2D, B: REAL_2D, hx: REAL_2D, vol: REAL, hg: REAL, params: REAL, fibre: VEC3, u: VEC3,
                 out: MAT3, out_fibre: REAL, out_w: REAL):
        for e in range(conn.shape[0]):
            H, HX, q = kinematics(conn, B, hx, u, e)
            F = ti.Matrix.identity(float, 3) + H
            a0 = fibre_of(fibre, e, fib)
            p = param_vector(params, n_par)
            sigma = pk1(F, a0, p) @ F.transpose() / F.determinant()  # Cauchy, (3, 3)
            n = F @ a0
            out[e] = sigma
            out_fibre[e] = n.dot(sigma @ n) / n.dot(n)
            out_w[e] = energy(F, a0, p)

    return forces, energies, stresses


__all__ = ["NODES", "DEVICE_FIELDS", "HOURGLASS_COEFFICIENT", "reference_data", "kernel_params", "kernels_for",
           "mean_gradients", "hourglass_vectors"]
