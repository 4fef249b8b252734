"""Device data and force kernel of the model's linear springs (all spring sets together)."""

import numpy as np
import taichi as ti

from .launch import kernel, serial_loop
from .types import INT, REAL, VEC3, int_array, real_array, vec3_array

NS_PER_SPRING = 20  # one thread's _spring_forces time per spring, float64, estimated (tiknee.solver.launch)


class SpringData:
    """All springs of a model: two force slots each (the second unused for ground springs).

    Arrays: spr_a, spr_b (i32, -1 = ground), spr_anchor (mm), spr_k (N/mm), spr_L0 (mm),
    spr_tension_only (i32 0/1). The axial forces of a solve (N, > 0 in tension) go to the
    State's ``spring_force``.
    """

    def __init__(self, specs, nodes: np.ndarray, slot_offset: int):
        self.names, self.ranges = [], {}
        a, b, anchor, k, L0, tens = [], [], [], [], [], []
        for s in specs:
            na = np.asarray(s.nodes_a, dtype=np.int64)
            bad = na[(na < 0) | (na >= len(nodes))]
            nb = None if s.nodes_b is None else np.asarray(s.nodes_b, dtype=np.int64)
            if nb is not None:
                bad = np.concatenate([bad, nb[(nb < 0) | (nb >= len(nodes))]])
            if bad.size:
                raise ValueError(f"Springs '{s.name}': node ids {bad[:10].tolist()} out of range 0..{len(nodes) - 1}")
            xa = nodes[na]
            xb = nodes[nb] if nb is not None else (xa if s.anchors is None else np.asarray(s.anchors, float))
            rest = np.linalg.norm(xb - xa, axis=1) if s.rest_length is None else \
                np.broadcast_to(np.asarray(s.rest_length, float), na.shape)
            start = sum(len(x) for x in a)
            self.ranges[s.name] = (start, start + len(na))
            self.names.append(s.name)
            a.append(na)
            b.append(nb if nb is not None else -np.ones_like(na))
            anchor.append(xb)
            k.append(np.broadcast_to(np.asarray(s.stiffness, float), na.shape))
            L0.append(rest)
            tens.append(np.full(na.shape, int(s.tension_only)))
        self.n = int(sum(len(x) for x in a))
        # a rest length of its own can load the reference state (the stable-step estimate's concern)
        self.prestressed = any(s.rest_length is not None for s in specs)
        self.slot_offset = slot_offset
        self._serial = serial_loop(self.n, NS_PER_SPRING)  # one thread for a few hundred springs
        self.node_a = np.concatenate(a) if a else np.zeros(0, np.int64)
        self.node_b = np.concatenate(b) if b else np.zeros(0, np.int64)
        self.stiffness = np.concatenate(k) if k else np.zeros(0)
        if self.n:
            self.spr_a = int_array(self.node_a)
            self.spr_b = int_array(self.node_b)
            self.spr_anchor = vec3_array(np.concatenate(anchor))
            self.spr_k = real_array(self.stiffness)
            self.spr_L0 = real_array(np.concatenate(L0))
            self.spr_tension_only = int_array(np.concatenate(tens))

    @property
    def n_slots(self) -> int:
        return 2 * self.n

    def slot_nodes(self) -> np.ndarray:
        """Node id of each slot (-1 for the ground end)."""
        return np.stack([self.node_a, self.node_b], axis=1).ravel()

    def new_force_array(self):
        """A device array for the springs' axial forces (N; one entry when there is no spring)."""
        return ti.ndarray(float, max(self.n, 1))

    def compute_forces(self, X, u, slot, force) -> None:
        """Spring forces into ``slot`` (from ``slot_offset``) and their axial forces into ``force``."""
        if self.n:
            _spring_forces(self.slot_offset, X, u, self.spr_a, self.spr_b, self.spr_anchor,
                           self.spr_k, self.spr_L0, self.spr_tension_only, force, slot, self._serial)


@kernel
def _spring_forces(off: ti.i32, X: VEC3, u: VEC3, spr_a: INT, spr_b: INT, spr_anchor: VEC3, spr_k: REAL,
                   spr_L0: REAL, spr_tension_only: INT, spr_force: REAL, slot: VEC3, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for s in range(spr_a.shape[0]):
        i = spr_a[s]
        j = spr_b[s]
        xa = X[i] + u[i]
        xb = spr_anchor[s]
        if j >= 0:
            xb = X[j] + u[j]
        d = xb - xa
        L = d.norm()
        f = ti.Vector([0.0, 0.0, 0.0])  # force on node a (internal-force sign: minus the pull)
        tension = 0.0
        if spr_L0[s] == 0.0:
            f = -spr_k[s] * d
            tension = spr_k[s] * L
        elif L > 0.0:
            tension = spr_k[s] * (L - spr_L0[s])
            if spr_tension_only[s] == 1 and tension < 0.0:
                tension = 0.0
            f = -tension / L * d
        spr_force[s] = tension
        slot[off + 2 * s] = f
        slot[off + 2 * s + 1] = -f
