"""Host-side convergence and energy accounting of a load step (NumPy, from host copies of a State).

Equilibrium (:meth:`Balance.measure`): the residual norm on the free DOFs (and on the free DOFs
of every rigid body) below ``tol_force`` times a force scale (the larger of the applied and
reaction force norms; the internal forces' norm only where neither is, a self-equilibrated
state), the net residual force of every part (the sum over its own
free nodes) below ``tol_force`` times the same scale, the moment residual of every rigid body and
the net residual moment of every part (about its centroid) below ``tol_force`` times a moment
scale, and the largest displacement change over the last ``check_every`` steps below
``tol_disp`` times the largest displacement. The per-part test matters on large parts: a
residual spread evenly over n nodes has a norm sqrt(n) times smaller than its sum (a deformable
tibia was measured with a residual norm of 0.54 N and a net 12.7 N out of balance over its 1236
nodes). The per-part moment test guards the same way against a residual couple, which has no net
force at all.
"""

from __future__ import annotations

import numpy as np

from .control import Control

ENERGY_RISE = 0.5
ENERGY_BOUND = 100.0
"""Divergence test (energy balance, as explicit codes check it). The step's total energy
H = kinetic + internal - work done on the model since the step began (applied loads, and
reactions at fixed and prescribed DOFs; the work summed by the trapezoidal rule between checks)
is what damping lowers. An unstable increment creates energy from nowhere: a run diverges when,
at two checks running, (1) H has risen above its value at the step's start by more than
``ENERGY_RISE`` times the energy in play (kinetic + internal + |work|) and (2) the kinetic plus
internal energy exceeds ``ENERGY_BOUND`` times the most the step's applied loads could supply
(each force's magnitude times the model's diagonal, each moment's times pi, plus the energy at
the step's start). Test (1) alone is not enough: a contact pushing initially overlapping
surfaces apart also creates strain energy that no load supplied (measured: the knee's first
checks, nearly all their 0.1 mJ), but little of it. A step with no applied load (prescribed
motion only) has no bound and is left to the NaN and inverted-element checks. A free body that
its load accelerates keeps H constant (kinetic energy = work): a mechanism, reported by
:class:`~tiknee.solver.errors.NotConvergedError`."""


def norm(a: np.ndarray) -> float:
    # a plain sum, not np.linalg.norm: multithreaded BLAS on a loaded 2-core machine costs ms
    return float(np.sqrt(np.sum(a * a)))


def stalled(history: list[tuple[int, float]], it: int, window: int) -> bool:
    """Whether the median residual of the last ``window`` increments is not 5 % below the median of
    the ``window`` before them (False until the checks span two windows)."""
    if not history or it - history[0][0] < 2 * window:
        return False
    recent = [r for i, r in history if i > it - window]
    before = [r for i, r in history if it - 2 * window < i <= it - window]
    return bool(before and np.median(recent) >= 0.95 * np.median(before))


def work(prev, now) -> float:
    """Work (mJ) between two :meth:`Balance.work_sample` samples, by the trapezoidal rule."""
    (u0, f0, q0, g0), (u1, f1, q1, g1) = prev, now
    return 0.5 * float(np.sum((f0 + f1) * (u1 - u0)) + np.sum((g0 + g1) * (q1 - q0)))


class EnergyBalance:
    """The divergence test of :data:`ENERGY_RISE` over one step: ``check`` at each convergence
    check with the free kinetic energy, the internal energy and a :meth:`Balance.work_sample`."""

    def __init__(self, h0: float, sample, load_bound: float):
        self.h0, self.sample, self.work = h0, sample, 0.0
        self.bound = h0 + load_bound if load_bound > 0 else np.inf  # no applied load: no bound, no test
        self.n_over, self.margin = 0, -np.inf  # consecutive checks over the limit; largest margin (1: at it)

    def check(self, ke: float, ie: float, sample) -> str | None:
        """Add the work since the last check; a description of the blow-up if the test trips, else None."""
        self.work += work(self.sample, sample)
        self.sample = sample
        rise, in_play = ke + ie - self.work - self.h0, ke + ie + abs(self.work)
        self.margin = max(self.margin, min(rise / (ENERGY_RISE * max(in_play, 1e-300)),
                                           (ke + ie) / (ENERGY_BOUND * self.bound)))
        over = rise > ENERGY_RISE * in_play and ke + ie > ENERGY_BOUND * self.bound
        self.n_over = self.n_over + 1 if over else 0
        if self.n_over < 2:
            return None
        return (f"kinetic {ke:.4g} + internal {ie:.4g} mJ against {self.work:.4g} mJ of work done on the model in "
                f"this step and {self.h0:.4g} mJ at its start: {rise:.4g} mJ came from nowhere, over "
                f"{ENERGY_BOUND:g} times the {self.bound:.4g} mJ the loads could supply")


class Balance:
    """The host-side measures of a model's equilibrium and energy (constant data of one model)."""

    def __init__(self, model):
        self.model = model
        self.diag = float(np.linalg.norm(np.ptp(np.asarray(model.mesh.nodes), axis=0)))
        own = model.node_body_np == -1
        self.fixed = (model.node_free_np == 0.0) & own[:, None]  # own fixed or prescribed DOFs: reactions
        self.free6 = model.bodies.rb_free.to_numpy()[: model.bodies.n] if model.bodies.n else np.zeros((0, 6))
        self.part_own = {}  # part -> its own (not slaved, not tied) nodes, for the net-force test
        for part in model.mesh.blocks:
            ids = model.mesh.part_nodes(part)
            ids = ids[own[ids]]
            if ids.size:
                self.part_own[part] = ids

    def _force_scale(self, target: Control, reac_norm: float, res_b: np.ndarray) -> float:
        # The force scale is the load the model carries (applied forces and reactions); the internal
        # forces set it only when there is neither (a self-equilibrated state, :meth:`measure`), since
        # their norm grows with the mesh and would loosen the test on large models.
        return max(norm(target.node_force), reac_norm, norm(target.body_load[:, :3]),
                   norm(res_b[:, :3] * (1 - self.free6[:, :3])))

    def _moment_scale(self, target: Control, res_b: np.ndarray, f_scale: float) -> float:
        return max(norm(target.body_load[:, 3:]), norm(res_b[:, 3:] * (1 - self.free6[:, 3:])), f_scale * self.diag)

    def screen(self, target: Control, sq_free: float, sq_fixed: float, res_b: np.ndarray) -> tuple[float, float]:
        """Lower bounds of :meth:`measure`'s residual and moment residual from the own nodes' sum of
        squared residuals on their free DOFs (``sq_free``) and on their fixed ones (``sq_fixed``, the
        reactions) and the bodies' residuals (B, 6): a state above the tolerance here is above it
        there. (0, 0) for a self-equilibrated state, whose scale needs the internal forces."""
        free6 = self.free6
        f_scale = self._force_scale(target, float(np.sqrt(sq_fixed)), res_b)
        if f_scale == 0.0:
            return 0.0, 0.0
        r_lb = np.sqrt(sq_free + float(np.sum((res_b[:, :3] * free6[:, :3]) ** 2))) / f_scale
        return float(r_lb), norm(res_b[:, 3:] * free6[:, 3:]) / self._moment_scale(target, res_b, f_scale)

    def measure(self, target: Control, u_last: np.ndarray, host: dict, body: dict):
        """Residual, moment residual and displacement change, from host copies of the state
        (``u`` and ``residual``; ``f_int`` only for a self-equilibrated state, which has no load
        to scale by) and of the bodies; also returns u and the reactions."""
        m = self.model
        u, r = host["u"], host["residual"]
        own = m.node_body_np == -1
        reac = np.where(self.fixed, -r, 0.0)
        free6 = self.free6
        res_b = body["residual"]
        bf_free = norm(res_b[:, :3] * free6[:, :3])
        bm_free = norm(res_b[:, 3:] * free6[:, 3:]) if m.bodies.n else 0.0
        f_scale = self._force_scale(target, norm(reac), res_b)
        if f_scale == 0.0:
            f_scale = float(norm(host["f_int"][own]))
        m_scale = self._moment_scale(target, res_b, f_scale)
        r_free = r * m.node_free_np  # after the tie transfer, unlike the device sum
        r_own = r_free[own]
        r_slid = self.slid_residual(r, body)
        r_abs = np.sqrt(float(np.sum(r_own * r_own)) + float(np.sum(r_slid * r_slid)) + bf_free ** 2)
        net = max((norm(r_free[ids].sum(axis=0)) for ids in self.part_own.values()), default=0.0)
        r_abs = max(r_abs, net)
        residual = r_abs / f_scale if f_scale > 0 else (0.0 if r_abs == 0 else np.inf)
        # every part's net residual moment too: a residual couple (a slowly turning heavy part)
        # has no net force and, spread over many nodes, a small norm
        x = m.nodes_np + u
        net_m = 0.0
        for ids in self.part_own.values():
            xi = x[ids]
            net_m = max(net_m, norm(np.cross(xi - xi.mean(axis=0), r_free[ids]).sum(axis=0)))
        bm_free = max(bm_free, net_m)
        m_res = bm_free / m_scale if m_scale > 0 else (0.0 if bm_free == 0 else np.inf)
        umax = float(np.abs(u).max(initial=0.0))
        du = float(np.abs(u - u_last).max(initial=0.0))
        disp_change = du / umax if umax > 0 else (0.0 if du == 0 else np.inf)
        return residual, m_res, disp_change, u, reac

    def work_sample(self, a: Control, b: Control, load_factor: float, host: dict,
                    body: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The energy balance's sample at ``load_factor`` between Controls a and b, from the host
        copies of the state (``State.to_numpy``) and the bodies (``BodyState.to_numpy``): nodal
        displacements u and the forces on them (applied plus reactions at fixed and prescribed
        DOFs), the bodies' motion q (B, 6: displacement, rotation vector) and the forces on it
        (applied plus reactions on held DOFs)."""
        m = self.model
        u, r = host["u"], host["residual"]
        f = a.node_force + load_factor * (b.node_force - a.node_force) + np.where(self.fixed, -r, 0.0)
        q = np.hstack([body["u"], body["rotation"]])
        fb = np.zeros_like(q)
        if m.bodies.n:
            free6 = self.free6
            fb = a.body_load + load_factor * (b.body_load - a.body_load) - body["residual"] * (1.0 - free6)
        return u, f, q, fb

    def load_bound(self, c: Control) -> float:
        """The most work a Control's applied loads could do on a quasi-static step (mJ): each nodal
        and body force's magnitude times the model's diagonal, each body moment's times pi."""
        size = lambda a: float(np.sum(np.sqrt(np.sum(a * a, axis=1))))  # noqa: E731  sum of the vectors' lengths
        return (size(c.node_force) + size(c.body_load[:, :3])) * self.diag + np.pi * size(c.body_load[:, 3:])

    def slid_residual(self, r: np.ndarray, body: dict) -> np.ndarray:
        """The residual (N) of each slid node along its turned axis (its own DOF), from host copies."""
        b = self.model.bodies
        if not b.slid_nodes.size:
            return np.zeros(0)
        n = np.einsum("nij,nj->ni", body["R"][b.slid_body], b.slid_axis)
        return np.sum(r[b.slid_nodes] * n, axis=1)

    def kinetic_free(self, v: np.ndarray, bodies) -> float:
        """Kinetic energy (mJ) of the free DOFs at nodal velocities v (host) and the bodies' motion
        (a BodyState): own nodes' free DOFs and the bodies' free DOFs. Prescribed motion carries
        kinetic energy that no force in the balance supplies (the prescription moves the mass), so
        it is left out of the balance."""
        m = self.model
        own = (m.node_body_np == -1)[:, None]
        ke = 0.5 * float(np.sum(m.node_mass_np[:, None] * (v * v) * m.node_free_np * own))
        b = m.bodies
        if b.n:
            free6 = self.free6
            vb, wb = bodies.rb_v.to_numpy()[: b.n] * free6[:, :3], bodies.rb_w.to_numpy()[: b.n] * free6[:, 3:]
            R, I0 = bodies.rb_R.to_numpy()[: b.n], b.rb_I0.to_numpy()[: b.n]
            Iw = np.einsum("bij,bjk,blk,bl->bi", R, I0, R, wb)  # (R I0 R^T) w
            ke += 0.5 * float(np.sum(b.rb_m.to_numpy()[: b.n, None] * vb * vb) + np.sum(wb * Iw))
            if b.slid_nodes.size:  # the slid nodes' own motion along their axes
                ke += 0.5 * float(np.sum(m.node_mass_np[b.slid_nodes]
                                         * bodies.slide_sv.to_numpy()[b.slid_members] ** 2))
        return ke
