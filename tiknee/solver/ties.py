"""Tied interfaces between non-matching meshes: set-up (NumPy) and the per-step kernels."""

import numpy as np
import taichi as ti
from scipy.spatial import cKDTree

from .contact_geometry import closest_on_triangle_np, triangles_of
from .types import INT, REAL, VEC3, int_array, vec3_array


class TieData:
    """All ties of a model. tie_slave (n,) node ids, tie_tri (n, 3) master node ids, tie_w (n, 3)
    barycentric weights; a static master node -> (tie, corner) CSR for the residual transfer."""

    def __init__(self, specs, mesh, nodes: np.ndarray):
        slaves, tris, ws = [], [], []
        for spec in specs:
            if spec.master not in mesh.surfaces:
                raise KeyError(f"Tie '{spec.name}': master surface '{spec.master}' is not in the mesh")
            if spec.slave in mesh.surfaces:
                s_nodes = mesh.surfaces[spec.slave].nodes
            elif spec.slave in mesh.node_sets:
                s_nodes = np.asarray(mesh.node_sets[spec.slave])
            else:
                raise KeyError(f"Tie '{spec.name}': slave '{spec.slave}' is neither a surface nor a node set")
            tri = triangles_of(mesh.surfaces[spec.master])
            m_nodes = np.unique(tri)
            s_nodes = np.setdiff1d(s_nodes, m_nodes)  # nodes shared by both sides are already tied
            x = nodes[tri]  # (n_tri, 3, 3)
            tree = cKDTree(x.mean(axis=1))
            k = min(8, len(tri))
            _, cand = tree.query(nodes[s_nodes], k=k)
            cand = cand.reshape(len(s_nodes), k)
            for s, cs in zip(s_nodes, cand):
                best = (np.inf, -1, None)
                for t in cs:
                    w = closest_on_triangle_np(nodes[s], *x[t])
                    d = np.linalg.norm(nodes[s] - w @ x[t])
                    if d < best[0] - 1e-15:
                        best = (d, t, w)
                if best[0] > spec.tolerance:
                    raise ValueError(f"Tie '{spec.name}': slave node {int(s)} is {best[0]:.4g} mm from master surface "
                                     f"'{spec.master}' (tolerance {spec.tolerance} mm)")
                slaves.append(int(s))
                tris.append(tri[best[1]])
                ws.append(best[2])
        self.n = len(slaves)
        self.slave = np.asarray(slaves, np.int64)
        self.tri = np.asarray(tris, np.int64).reshape(-1, 3)
        self.w = np.asarray(ws, float).reshape(-1, 3)
        if self.n and len(np.unique(self.slave)) != self.n:
            dup = np.unique(self.slave[np.unique(self.slave, return_counts=True)[1] > 1])
            raise ValueError(f"ties: nodes {dup[:10].tolist()} are tied twice")
        both = np.intersect1d(self.slave, self.tri)
        if both.size:
            raise ValueError(f"ties: nodes {both[:10].tolist()} are both tied slaves and masters of a tie; "
                             "chained ties are not supported")
        if not self.n:
            return
        flat = self.tri.ravel()
        order = np.argsort(flat, kind="stable")
        self.master_nodes = np.unique(flat)
        start = np.searchsorted(flat[order], self.master_nodes)
        self.tm_node = int_array(self.master_nodes)
        self.tm_start = int_array(np.append(start, len(flat)))
        self.tm_adj = int_array(order)
        self.t_slave = int_array(self.slave)
        self.t_tri = ti.Vector.ndarray(3, ti.i32, self.n)
        self.t_tri.from_numpy(self.tri.astype(np.int32))
        self.t_w = vec3_array(self.w)

    def lump_mass(self, mass: np.ndarray) -> np.ndarray:
        """Masses with each tied slave's mass passed to its master nodes (row-sum of T^T M T)."""
        out = mass.copy()
        if self.n:
            np.add.at(out, self.tri, self.w * mass[self.slave][:, None])
            out[self.slave] = 0.0
        return out

    def transfer(self, r) -> None:
        if self.n:
            _transfer(self.tm_node, self.tm_start, self.tm_adj, self.t_slave, self.t_w, r)

    def place(self, u, v) -> None:
        if self.n:
            _place(self.t_slave, self.t_tri, self.t_w, u, v)


@ti.kernel
def _transfer(tm_node: INT, tm_start: INT, tm_adj: INT, t_slave: INT, t_w: VEC3, r: VEC3):
    for j in range(tm_node.shape[0]):
        f = ti.Vector([0.0, 0.0, 0.0])
        for e in range(tm_start[j], tm_start[j + 1]):
            t = tm_adj[e] // 3
            f += t_w[t][tm_adj[e] % 3] * r[t_slave[t]]
        r[tm_node[j]] += f


@ti.kernel
def _place(t_slave: INT, t_tri: ti.types.ndarray(ndim=1), t_w: VEC3, u: VEC3, v: VEC3):
    for t in range(t_slave.shape[0]):
        a, b, c = t_tri[t][0], t_tri[t][1], t_tri[t][2]
        w = t_w[t]
        u[t_slave[t]] = w[0] * u[a] + w[1] * u[b] + w[2] * u[c]
        v[t_slave[t]] = w[0] * v[a] + w[1] * v[b] + w[2] * v[c]
