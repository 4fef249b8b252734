"""Per-step node kernels of the explicit integrator: gather, sums, central-difference update.

Sums are taken block by block in a fixed order (a parallel loop over blocks, a serial loop inside
each, then a serial loop over blocks), so every result is identical from run to run, unlike float
atomics.

``sums`` (ndarray float (Sum.N,), in the :class:`~tiknee.solver.state.State`) holds the
increment's totals and the damping scheme's state, indexed by the names of :class:`Sum`.
"""

import taichi as ti

from .launch import kernel
from .types import INT, REAL, VEC3



class Sum:
    """Indices into the ``sums`` array: MV2 = sum m v.v (tonne mm^2/s^2), VDF = sum v.(f_int -
    f_int_prev) (the adaptive damping's secant stiffness), R2 = sum of squared residuals on free
    DOFs (N^2), KE = kinetic energy (mJ), C = damping coefficient (1/s), RESET = 1 to zero the
    velocities, KE_PREV = kinetic energy of the previous increment (kinetic damping)."""

    MV2, VDF, R2, KE, C, RESET, KE_PREV = range(7)
    N = 8


# one thread's time per node, float64, estimated (tiknee.solver.launch: small models run these on one thread)
NS_PER_NODE_GATHER = 40  # gather_residual (about 20 slots per node)
NS_PER_NODE_UPDATE = 8  # update_nodes
BLOCK = 128


@kernel
def gather_residual(n_nodes: ti.i32, load_factor: float, slot: VEC3, adj_start: INT, adj: INT, f: VEC3, fprev: VEC3,
                    r: VEC3, fext_a: VEC3, fext_b: VEC3, v: VEC3, mass: REAL, free: VEC3, body: INT,
                    block_sums: VEC3, sums: REAL, serial: ti.template()):
    n_blocks = (n_nodes + BLOCK - 1) // BLOCK
    ti.loop_config(serialize=serial)
    for blk in range(n_blocks):
        mv2 = 0.0
        vdf = 0.0
        r2 = 0.0
        for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, n_nodes)):
            fi = ti.Vector([0.0, 0.0, 0.0])
            for j in range(adj_start[i], adj_start[i + 1]):
                fi += slot[adj[j]]
            ri = fext_a[i] + load_factor * (fext_b[i] - fext_a[i]) - fi
            vi = v[i]
            mv2 += mass[i] * vi.dot(vi)
            vdf += vi.dot(fi - fprev[i])
            if body[i] == -1:  # own DOFs (not slaved to a body or tied)
                rf = ri * free[i]
                r2 += rf.dot(rf)
            f[i] = fi
            fprev[i] = fi
            r[i] = ri
        block_sums[blk] = ti.Vector([mv2, vdf, r2])
    # serial, fixed-order total over blocks
    ti.loop_config(serialize=True)
    for _ in range(1):
        t = ti.Vector([0.0, 0.0, 0.0])
        for blk in range(n_blocks):
            t += block_sums[blk]
        sums[Sum.MV2] = t[0]
        sums[Sum.VDF] = t[1]
        sums[Sum.R2] = t[2]
        sums[Sum.KE] = 0.5 * t[0]


@kernel
def update_nodes(n_nodes: ti.i32, dt: float, load_factor_next: float, u: VEC3, v: VEC3, r: VEC3, minv: REAL,
                 free: VEC3, body: INT, up_a: VEC3, up_b: VEC3, sums: REAL, serial: ti.template()):
    h = 0.5 * sums[Sum.C] * dt
    reset = sums[Sum.RESET]
    ti.loop_config(serialize=serial)
    for i in range(n_nodes):
        if body[i] == -1:
            vi = v[i] * (1.0 - reset)
            # after a reset, a half step from rest (kinetic damping)
            vn = ((1.0 - h) * vi + (1.0 - 0.5 * reset) * dt * minv[i] * r[i]) / (1.0 + h)
            un = u[i] + dt * vn
            target = up_a[i] + load_factor_next * (up_b[i] - up_a[i])
            for k in ti.static(range(3)):
                if free[i][k] == 0.0:
                    vn[k] = (target[k] - u[i][k]) / dt
                    un[k] = target[k]
            v[i] = vn
            u[i] = un


@kernel
def nodal_sum(slot: VEC3, adj_start: INT, adj: INT, f: VEC3):
    """f_i = sum of node i's slot forces (the gather alone, for diagnostics)."""
    for i in range(f.shape[0]):
        fi = ti.Vector([0.0, 0.0, 0.0])
        for j in range(adj_start[i], adj_start[i + 1]):
            fi += slot[adj[j]]
        f[i] = fi


@kernel
def residual_sums(n_nodes: ti.i32, r: VEC3, free: VEC3, body: INT, block_sums: VEC3, out: REAL,
                  serial: ti.template()):
    """out[0] = sum of squared residuals on the own (not slaved, not tied) nodes' free DOFs, out[1]
    the same on their fixed DOFs (the reactions), in a fixed order (the equilibrium screen between
    convergence checks; ``block_sums`` is scratch)."""
    n_blocks = (n_nodes + BLOCK - 1) // BLOCK
    ti.loop_config(serialize=serial)
    for blk in range(n_blocks):
        on_free = 0.0
        on_fixed = 0.0
        for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, n_nodes)):
            if body[i] == -1:
                for k in ti.static(range(3)):
                    if free[i][k] == 0.0:
                        on_fixed += r[i][k] * r[i][k]
                    else:
                        on_free += r[i][k] * r[i][k]
        block_sums[blk] = ti.Vector([on_free, on_fixed, 0.0])
    ti.loop_config(serialize=True)
    for _ in range(1):
        t = ti.Vector([0.0, 0.0, 0.0])
        for blk in range(n_blocks):
            t += block_sums[blk]
        out[0] = t[0]
        out[1] = t[1]
