"""Creep jumps: a secant step of each free rigid body, with the soft tissue it carries, along its creep.

A damped explicit relaxation moves a body held by soft restraints (the tibia by its ligaments)
slowly: each kinetic-damping reset, set off by the fast modes, takes its velocity away again.
:class:`CreepJump` watches the convergence checks of a step, and where the bodies have moved
along one direction with their residual falling linearly along it, it moves them to where that
line crosses zero, in one go, together with the soft tissue between them: the bodies' rigid
motion is extended to every node by harmonic weights (1 on the body's own nodes, 0 on every
other body's and on fixed nodes, harmonic over the mesh's element graph in between). A jump
that leaves the residual higher three checks later is undone (the state restored from a
snapshot taken before it), and the step then goes on without jumps. Everything is host-side
NumPy on the state's arrays at a check, in a fixed order: a run repeats bitwise, and a run
resumed at a state boundary repeats the uninterrupted one.
"""

from __future__ import annotations

import numpy as np

from .kernels import Sum
from .rigid import rotation_from_vector_np

HISTORY = 6
"""Checks a jump's secant is fitted to (the bodies' displacement along their last change, and
their residual along it)."""
MIN_R2 = 0.9
"""How straight that residual must fall along the motion (coefficient of determination)."""
MAX_STEP = 2.0
"""The longest jump, as a multiple of the motion over the last :data:`HISTORY` checks."""
GUARD = 3
"""Checks after a jump at which its residual is compared with the residual before it."""
JUMP_ABOVE = 10.0
"""A jump is taken only at a check whose residual is above this many times the step's
tolerance. Far from equilibrium a creeping body's residual falls along its motion as a line;
near the tolerance the fast modes' share of the residual is as large as that line's fall
(docs/benchmarks.md has the cases)."""


def element_graph(model):
    """The mesh's node graph (an edge between two nodes of one element, counted once) as a
    sparse (n_nodes, n_nodes) matrix, and each node's connected piece; None for a mesh without
    elements."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    n = model.n_nodes
    rows, cols = [], []
    for blk in model.mesh.blocks.values():
        conn = np.asarray(blk.conn)
        for a in range(conn.shape[1]):
            for b in range(conn.shape[1]):
                if a != b:
                    rows.append(conn[:, a])
                    cols.append(conn[:, b])
    if not rows:
        return None
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    adj = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
    adj.data[:] = 1.0  # an edge counts once, however many elements share it
    return adj, connected_components(adj, directed=False)[1]


def harmonic_weights(model, body: int, graph=None) -> np.ndarray:
    """How much of body ``body``'s rigid motion each node takes (n_nodes,).

    1 on the body's own nodes (slaved or slid), 0 on every other body's and on own nodes with a
    fixed DOF, harmonic over the mesh's element graph in between (each node the mean of its
    neighbours). A piece of the graph that holds none of those nodes (a part joined to the rest
    only by ties or springs, a node of no element) takes 0. Solved by a sparse direct solve
    (deterministic) with BLAS on one thread. ``graph``: :func:`element_graph` (made here if None).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from .timestep import one_blas_thread

    nb = model.node_body_np
    w = np.zeros(model.n_nodes)
    w[nb == body] = 1.0
    graph = element_graph(model) if graph is None else graph
    if graph is None:
        return w
    adj, piece = graph
    fixed = (model.node_free_np == 0.0).any(axis=1) & (nb == -1)
    known = (nb >= 0) | fixed
    anchored = np.zeros(piece.max() + 1, bool)
    anchored[piece[known]] = True
    rest = ~known & anchored[piece]  # unknown nodes of pieces that hold a known node (none isolated)
    if rest.any():
        lap = sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj
        with one_blas_thread():
            w[rest] = spla.spsolve(lap[rest][:, rest].tocsc(), -(lap[rest][:, known] @ w[known]))
    return np.clip(w, 0.0, 1.0)


class CreepJump:
    """Creep jumps of a model's free rigid bodies (module docstring) for a :class:`~tiknee.solver.Solver`.

    :meth:`start` at each step; :meth:`observe` at each regular convergence check after the ramp
    that has not converged. ``jumps`` counts this step's jumps, ``undone`` the one undone (at
    most one). The bodies' coordinates are their translations and rotation vectors; a jump turns
    a body by exp(dtheta) in the spatial frame, which the rotation vectors' differences describe
    while the bodies' rotations stay small (the knee's tibia: below a few degrees).
    """

    def __init__(self, model):
        b = model.bodies
        body_free = b.rb_free.to_numpy() if b.n else np.zeros((0, 6))
        self.bodies = [k for k in range(b.n) if body_free[k].any()]
        self.dofs = [np.flatnonzero(body_free[k]) for k in self.bodies]
        graph = element_graph(model) if self.bodies else None  # one graph for every body's weights
        self.weights = np.array([harmonic_weights(model, k, graph) for k in self.bodies]).reshape(len(self.bodies),
                                                                                                    model.n_nodes)
        self.ref0 = b.rb_X.to_numpy() if b.n else np.zeros((0, 3))
        self.own = model.node_body_np == -1
        self.node_free = model.node_free_np
        self.slid = [b.slid_nodes[b.slid_body == k] for k in self.bodies] if b.n else []
        self.start()

    def start(self) -> None:
        """Forget the last step's checks (a new step)."""
        self.history: list[tuple[np.ndarray, np.ndarray]] = []
        self.guard = None  # (increment, residual, snapshot) of the jump on trial
        self.off = False
        self.jumps = 0
        self.undone = 0

    def _coarse(self, model, host: dict, body: dict):
        """The bodies' free coordinates (translation mm, rotation vector rad) and the residual on
        them (force N, moment N mm about each body's moved reference point, as the bodies' own
        residual is taken), the soft tissue's residual counted by its weights; and each body's
        moved reference point and the nodes' current positions."""
        r = host["residual"] * self.node_free * self.own[:, None]
        x = model.nodes_np + host["u"]
        q, g, refs = [], [], []
        for k, b in enumerate(self.bodies):
            ref = self.ref0[b] + body["u"][b]
            rw = r * self.weights[k][:, None]
            res = body["residual"][b] + np.concatenate([rw.sum(axis=0), np.cross(x - ref, rw).sum(axis=0)])
            q.append(np.concatenate([body["u"][b], body["rotation"][b]])[self.dofs[k]])
            g.append(res[self.dofs[k]])
            refs.append(ref)
        return np.concatenate(q), np.concatenate(g), refs, x

    def observe(self, solver, increment: int, residual: float, check_every: int, tol: float, host: dict,
                body: dict) -> None:
        """One check: judge a jump on trial, or record the check and jump where the secant allows.

        ``residual`` is the check's relative residual (the larger of force and moment), ``tol``
        the step's ``tol_force``; ``host`` and ``body`` the check's host copies
        (``State.to_numpy()``, ``BodyState.to_numpy()``).
        """
        if self.off or not self.bodies:
            return
        if self.guard is not None:
            at, before, snap = self.guard
            if increment - at < GUARD * check_every:
                return
            self.guard = None
            if residual > before:  # the jump did not help: back to before it, and no more jumps this step
                solver.restore(snap)
                self.undone += 1
                self.off = True
                return
        q, g, refs, x = self._coarse(solver.model, host, body)
        self.history.append((q, g))
        if len(self.history) < HISTORY or residual <= JUMP_ABOVE * tol:
            return
        Q = np.array([h[0] for h in self.history[-HISTORY:]])
        G = np.array([h[1] for h in self.history[-HISTORY:]])
        d = Q[-1] - Q[0]
        size = float(np.linalg.norm(d))
        if not size > 0.0:
            return
        d = d / size
        along = (Q - Q[0]) @ d  # each check's place along the motion
        work = G @ d  # the residual's work along the motion, per unit of it
        slope, icpt = np.polyfit(along, work, 1)
        spread = float(np.sum((work - work.mean()) ** 2))
        r2 = 1.0 - float(np.sum((work - (slope * along + icpt)) ** 2)) / spread if spread > 0.0 else 0.0
        if not slope < 0.0 or r2 < MIN_R2:
            return
        step = -icpt / slope - along[-1]
        if not 0.0 < step <= MAX_STEP * size:
            return
        self.guard = (increment, residual, solver.snapshot())
        self._jump(solver, step * d, refs, host["u"], x)
        self.history.clear()
        self.jumps += 1

    def _jump(self, solver, dq: np.ndarray, refs, u: np.ndarray, x: np.ndarray) -> None:
        """Move the bodies by dq (their free coordinates), their slid nodes with them and the soft
        tissue by its weights; every velocity zeroed. The next increment starts from rest with a
        full step: kinetic damping's memory of the last kinetic energy is cleared, so it does not
        take the stop for a peak (docs/benchmarks.md: the reset's half step did worse)."""
        m, s = solver.model, solver.state
        bodies = s.bodies
        rb_u, rb_R = bodies.rb_u.to_numpy(), bodies.rb_R.to_numpy()
        du = np.zeros(u.shape)
        slid = np.zeros(u.shape)
        i = 0
        for k, b in enumerate(self.bodies):
            move = np.zeros(6)
            move[self.dofs[k]] = dq[i:i + self.dofs[k].size]
            i += self.dofs[k].size
            t, th = move[:3], move[3:]
            du += self.weights[k][:, None] * (t + np.cross(th, x - refs[k]))
            j = self.slid[k]  # a slid node keeps its offset along the axis, which turns with the body
            slid[j] = t + np.cross(th, x[j] - refs[k])
            rb_u[b] += t
            rb_R[b] = rotation_from_vector_np(th) @ rb_R[b]
        du *= self.node_free * self.own[:, None]
        s.node_u.from_numpy(u + du + slid)
        s.node_v.from_numpy(np.zeros(u.shape))
        bodies.rb_u.from_numpy(rb_u)
        bodies.rb_R.from_numpy(rb_R)
        zero = np.zeros((bodies.n, 3))
        bodies.rb_v.from_numpy(zero)
        bodies.rb_w.from_numpy(zero)
        m.bodies.place_members(bodies, m.node_X, s.node_u, s.node_v)
        m.ties.place(s.node_u, s.node_v)
        for cs in s.contacts:
            cs.invalidate_grid()
        sums = s.sums.to_numpy()
        sums[Sum.KE_PREV] = 0.0
        s.sums.from_numpy(sums)
