"""Linear tetrahedron (T4), one integration point, total Lagrangian.

Reference data: Dm^-1 with Dm = [X1-X0, X2-X0, X3-X0] (columns) and the volume V; then
F = I + [u1-u0, u2-u0, u3-u0] Dm^-1 and the internal nodal forces are the columns of
V P Dm^-T for nodes 1..3, node 0 taking minus their sum.
"""


import functools

import numpy as np
import taichi as ti

from .launch import kernel
from .element_funcs import fibre_of, param_vector
from .types import INT_2D, MAT3, REAL, VEC3

# one thread's force-kernel time per element, float64, for tiknee.solver.launch's choice between a
# serial and a parallel loop: a round figure of the measured one (docs/benchmarks.md) suffices there
NS_PER_ELEMENT = 50
NODES = 4
DEVICE_FIELDS = ("Dm_inv", "vol")
LANES = 2  # elements per iteration of the force kernel


def reference_data(nodes: np.ndarray, conn: np.ndarray) -> dict[str, np.ndarray]:
    """Dm_inv (n_elem, 3, 3), vol (n_elem,) mm^3, node_volume (n_elem, 4) mm^3 (lumped), length (n_elem,) mm.

    ``length`` is the smallest altitude 3V / A_max, the element's characteristic length for the
    stable time step.
    """
    X = nodes[conn]  # (n_elem, 4, 3)
    Dm = np.stack([X[:, 1] - X[:, 0], X[:, 2] - X[:, 0], X[:, 3] - X[:, 0]], axis=2)
    vol = np.linalg.det(Dm) / 6.0
    faces = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
    area = np.stack([0.5 * np.linalg.norm(np.cross(X[:, b] - X[:, a], X[:, c] - X[:, a]), axis=1)
                     for a, b, c in faces], axis=1)
    return {"Dm_inv": np.linalg.inv(Dm), "vol": vol,
            "node_volume": np.repeat(vol[:, None] / 4.0, 4, axis=1),
            "length": 3.0 * vol / area.max(axis=1)}


@functools.cache
def kernels_for(material_cls):
    """(forces, energies, stresses) kernels of T4 elements of a material class, compiled once per process."""
    pk1, energy = material_cls.ti_pk1, material_cls.ti_energy
    fib, n_par = material_cls.needs_fibre, material_cls.n_params

    @ti.func
    def deformation(conn: ti.template(), Dm_inv: ti.template(), u: ti.template(), e):
        u0 = u[conn[e, 0]]
        Du = ti.Matrix.cols([u[conn[e, 1]] - u0, u[conn[e, 2]] - u0, u[conn[e, 3]] - u0])
        return ti.Matrix.identity(float, 3) + Du @ Dm_inv[e]

    @kernel
    def forces(conn: INT_2D, Dm_inv: MAT3, vol: REAL, params: REAL, fibre: VEC3, u: VEC3, slot: VEC3,
               off: ti.i32, serial: ti.template()):
        # LANES elements per iteration, their stress updates written one after the other: each
        # update is a long chain of dependent operations (pow in the neo-Hookean law), and two
        # independent chains side by side let the core overlap them (T4 neo-Hookean float64,
        # 1e5 elements of scenarios/bench_elements.py's block, one thread: 47.7 ns per element
        # against 61.9 with one lane; four lanes were no faster). Each element's arithmetic is
        # unchanged, so results stay identical from run to run.
        n = conn.shape[0]
        ti.loop_config(serialize=serial)  # small groups on one thread (tiknee.solver.launch)
        for eb in range((n + LANES - 1) // LANES):
            p = param_vector(params, n_par)
            es = [ti.min(eb * LANES + k, n - 1) for k in ti.static(range(LANES))]
            Fs = [deformation(conn, Dm_inv, u, es[k]) for k in ti.static(range(LANES))]
            Ps = [pk1(Fs[k], fibre_of(fibre, es[k], fib), p) for k in ti.static(range(LANES))]
            for k in ti.static(range(LANES)):
                e = es[k]
                H = vol[e] * Ps[k] @ Dm_inv[e].transpose()  # (3, 3): nodes 1..3
                f1 = ti.Vector([H[0, 0], H[1, 0], H[2, 0]])
                f2 = ti.Vector([H[0, 1], H[1, 1], H[2, 1]])
                f3 = ti.Vector([H[0, 2], H[1, 2], H[2, 2]])
                if eb * LANES + k < n:  # the last pair of an odd count repeats its element
                    base = off + 4 * e
                    slot[base] = -(f1 + f2 + f3)
                    slot[base + 1] = f1
                    slot[base + 2] = f2
                    slot[base + 3] = f3

    @kernel
    def energies(conn: INT_2D, Dm_inv: MAT3, vol: REAL, params: REAL, fibre: VEC3, u: VEC3, out: REAL,
                 out_J: REAL):
        for e in range(conn.shape[0]):
            F = deformation(conn, Dm_inv, u, e)
            out[e] = vol[e] * energy(F, fibre_of(fibre, e, fib), param_vector(params, n_par))
            out_J[e] = F.determinant()

    @kernel
    def stresses(conn: INT_2D, Dm_inv: MAT3, vol: REAL, params: REAL, fibre: VEC3, u: VEC3, out: MAT3,
                 out_fibre: REAL, out_w: REAL):
        for e in range(conn.shape[0]):
            F = deformation(conn, Dm_inv, u, e)
            a0 = fibre_of(fibre, e, fib)
            p = param_vector(params, n_par)
            sigma = pk1(F, a0, p) @ F.transpose() / F.determinant()  # Cauchy, (3, 3)
            n = F @ a0  # the fibre in the deformed configuration
            out[e] = sigma
            out_fibre[e] = n.dot(sigma @ n) / n.dot(n)
            out_w[e] = energy(F, a0, p)

    return forces, energies, stresses
