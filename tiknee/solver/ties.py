"""Tied interfaces between non-matching meshes: set-up (NumPy) and the per-step kernels.

A tie is a linear constraint u_s = sum_a T_sa u_a for each slave node (rows of T stored as CSR);
slave masses and residuals pass to the master nodes with T^T (row-sum lumped T^T M T and T^T r),
both through static adjacency, so sums are in a fixed order.
"""

import numpy as np
import taichi as ti
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from .contact_geometry import closest_on_triangle_np, triangles_of
from .csr import group_by_key
from .launch import kernel, serial_loop
from .mortar import mortar_weights
from .types import INT, REAL, VEC3, int_array, real_array

NS_PER_TIE_NODE = 20  # one thread's _transfer / _place time per node, float64, estimated (tiknee.solver.launch)


def _node_to_surface_rows(spec, s_nodes, tri, nodes):
    x = nodes[tri]
    tree = cKDTree(x.mean(axis=1))
    k = min(8, len(tri))
    _, cand = tree.query(nodes[s_nodes], k=k)
    rows = []
    for s, cs in zip(s_nodes, np.asarray(cand).reshape(len(s_nodes), k)):
        best = (np.inf, -1, None)
        for t in cs:
            w = closest_on_triangle_np(nodes[s], *x[t])
            d = np.linalg.norm(nodes[s] - w @ x[t])
            if d < best[0] - 1e-15:
                best = (d, t, w)
        if best[0] > spec.tolerance:
            raise ValueError(f"Tie '{spec.name}': slave node {int(s)} is {best[0]:.4g} mm from master surface "
                             f"'{spec.master}' (tolerance {spec.tolerance} mm)")
        rows.append(sorted(zip(tri[best[1]].tolist(), best[2].tolist())))
    return rows


class TieData:
    """All ties of a model: slave (n,) node ids; row_start (n+1,), row_node, row_w the rows of T
    (and T itself, a scipy CSR matrix);
    a transposed CSR (master node -> entries) for the residual transfer."""

    def __init__(self, specs, mesh, nodes: np.ndarray):
        slaves, rows = [], []
        for spec in specs:
            if spec.master not in mesh.surfaces:
                raise KeyError(f"Tie '{spec.name}': master surface '{spec.master}' is not in the mesh")
            tri = triangles_of(mesh.surfaces[spec.master])
            m_nodes = np.unique(tri)
            if spec.method == "mortar":
                if spec.slave not in mesh.surfaces:
                    raise KeyError(f"Tie '{spec.name}': a mortar tie needs a slave surface; '{spec.slave}' is not one")
                surf = mesh.surfaces[spec.slave]
                _check_gap(spec, surf.nodes, tri, nodes)
                s_nodes, s_rows = mortar_weights(nodes, np.asarray(surf.facets),
                                                 np.asarray(mesh.surfaces[spec.master].facets))
                keep = ~np.isin(s_nodes, m_nodes)  # nodes on both sides are already tied
                s_nodes, s_rows = s_nodes[keep], [r for r, k in zip(s_rows, keep) if k]
            else:
                if spec.slave in mesh.surfaces:
                    s_nodes = mesh.surfaces[spec.slave].nodes
                elif spec.slave in mesh.node_sets:
                    s_nodes = np.asarray(mesh.node_sets[spec.slave])
                else:
                    raise KeyError(f"Tie '{spec.name}': slave '{spec.slave}' is neither a surface nor a node set")
                s_nodes = np.setdiff1d(s_nodes, m_nodes)
                s_rows = _node_to_surface_rows(spec, s_nodes, tri, nodes)
            slaves += [int(s) for s in s_nodes]
            rows += s_rows
        self.n = len(slaves)
        self.slave = np.asarray(slaves, np.int64)
        if self.n and len(np.unique(self.slave)) != self.n:
            u, c = np.unique(self.slave, return_counts=True)
            raise ValueError(f"ties: nodes {u[c > 1][:10].tolist()} are tied twice")
        counts = np.array([len(r) for r in rows], np.int64)
        self.row_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.row_node = np.array([a for r in rows for a, _ in r], np.int64)
        self.row_w = np.array([w for r in rows for _, w in r], float)
        # T as a sparse (n_slave, n_nodes) matrix, for host-side operators (stable step) and tests
        self.T = csr_matrix((self.row_w, self.row_node, self.row_start), shape=(self.n, len(nodes)))
        both = np.intersect1d(self.slave, self.row_node)
        if both.size:
            raise ValueError(f"ties: nodes {both[:10].tolist()} are both tied slaves and masters of a tie; "
                             "chained ties are not supported")
        if not self.n:
            return
        self.master_nodes = np.unique(self.row_node)
        order, start = group_by_key(np.searchsorted(self.master_nodes, self.row_node), len(self.master_nodes))
        entry_slave = np.repeat(np.arange(self.n), counts)
        self.d_row_start, self.d_row_node, self.d_row_w = (int_array(self.row_start), int_array(self.row_node),
                                                           real_array(self.row_w))
        self.d_slave = int_array(self.slave)
        self.tm_node = int_array(self.master_nodes)
        self._serial = (serial_loop(len(self.master_nodes), NS_PER_TIE_NODE),
                        serial_loop(len(self.slave), NS_PER_TIE_NODE))
        self.tm_start = int_array(start)
        self.tm_entry = int_array(order)
        self.tm_entry_slave = int_array(self.slave[entry_slave[order]])  # in the sorted entry order

    def lump_mass(self, mass: np.ndarray) -> np.ndarray:
        """Masses with each tied slave's mass passed to its master nodes by |T| (dual mortar weights
        can be negative; any positive lumping serves a quasi-static run, and the stable step is
        estimated for this one, with T in the operator)."""
        out = mass.copy()
        if self.n:
            per_entry = np.repeat(mass[self.slave], np.diff(self.row_start)) * np.abs(self.row_w)
            np.add.at(out, self.row_node, per_entry)
            out[self.slave] = 0.0
        return out

    def transfer(self, r) -> None:
        if self.n:
            _transfer(self.tm_node, self.tm_start, self.tm_entry, self.tm_entry_slave, self.d_row_w, r, self._serial[0])

    def place(self, u, v) -> None:
        if self.n:
            _place(self.d_slave, self.d_row_start, self.d_row_node, self.d_row_w, u, v, self._serial[1])


def _check_gap(spec, s_nodes, tri, nodes):
    """The slave nodes must lie on the master surface, within the tie's tolerance."""
    _node_to_surface_rows(spec, np.setdiff1d(s_nodes, np.unique(tri)), tri, nodes)


@kernel
def _transfer(tm_node: INT, tm_start: INT, tm_entry: INT, tm_entry_slave: INT, row_w: REAL, r: VEC3,
              serial: ti.template()):
    ti.loop_config(serialize=serial)
    for j in range(tm_node.shape[0]):
        f = ti.Vector([0.0, 0.0, 0.0])
        for e in range(tm_start[j], tm_start[j + 1]):
            f += row_w[tm_entry[e]] * r[tm_entry_slave[e]]
        r[tm_node[j]] += f


@kernel
def _place(slave: INT, row_start: INT, row_node: INT, row_w: REAL, u: VEC3, v: VEC3, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for t in range(slave.shape[0]):
        us = ti.Vector([0.0, 0.0, 0.0])
        vs = ti.Vector([0.0, 0.0, 0.0])
        for e in range(row_start[t], row_start[t + 1]):
            us += row_w[e] * u[row_node[e]]
            vs += row_w[e] * v[row_node[e]]
        u[slave[t]] = us
        v[slave[t]] = vs
