"""Explicit dynamic relaxation to quasi-static equilibrium over a path of load steps.

Each step ramps the loads and prescribed motions smoothly (lambda = 3 s^2 - 2 s^3) from the
previous step's Control to its own, then holds them until equilibrium: the residual norm on the
free DOFs (and on the free DOFs of every rigid body) below ``tol_force`` times a force scale
(the largest of the external, reaction and internal force norms), the net residual force of
every part (the sum over its own free nodes) below ``tol_force`` times the same scale, the moment
residual of every rigid body and the net residual moment of every part (about its centroid)
below ``tol_force`` times a moment scale, and the largest
displacement change over the last ``check_every`` steps below ``tol_disp`` times the largest
displacement. The per-part test matters on large parts: a residual spread evenly over n nodes has
a norm sqrt(n) times smaller than its sum (a deformable tibia was measured with a residual norm of
0.54 N and a net 12.7 N out of balance over its 1236 nodes). The per-part moment test guards the
same way against a residual couple, which has no net force at all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import taichi as ti

from .control import Control
from .damping import AdaptiveDamping
from .errors import DivergenceError, NotConvergedError
from .kernels import (BLOCK, G_C, G_KE, G_R2, N_GLOB, NS_PER_NODE_GATHER, NS_PER_NODE_UPDATE, gather_residual,
                      update_nodes)
from .launch import serial_loop
from .state import State
from .timestep import max_frequency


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
:class:`NotConvergedError`."""


@dataclass(frozen=True)
class LoadStep:
    """One step of the load path: ramp to ``control`` over ``ramp_steps`` increments, then relax.

    With ``accept_force`` set, a step whose residual is below ``accept_force`` and whose median
    residual over the last ``stall_steps`` increments is not 5 % below the median over the
    ``stall_steps`` before them ends there, and its result says ``converged=False`` (the
    relaxation has stalled above ``tol_force``, near equilibrium); by default such a step runs on
    to ``max_steps`` and raises :class:`NotConvergedError`. Medians of two windows compare the
    trend: a residual that dipped right after the ramp, rose and is falling back is not taken for
    a stalled one (a deformable-bone knee state judged by its lowest residual, first against the
    best since the ramp and then window against window, was cut short while it was still
    converging).
    """

    name: str
    control: Control
    ramp_steps: int = 500
    max_steps: int = 200_000
    tol_force: float = 1e-6
    tol_disp: float = 1e-6
    check_every: int = 50
    accept_force: float | None = None
    stall_steps: int = 3000

    def __post_init__(self) -> None:
        for k in ("ramp_steps", "max_steps", "check_every"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"LoadStep '{self.name}'.{k} = {getattr(self, k)}: expected an integer >= 1")
        for k in ("tol_force", "tol_disp"):
            if not getattr(self, k) > 0.0:
                raise ValueError(f"LoadStep '{self.name}'.{k} = {getattr(self, k)}: expected > 0")
        if self.accept_force is not None and not self.accept_force >= self.tol_force:
            raise ValueError(f"LoadStep '{self.name}'.accept_force = {self.accept_force}: expected >= tol_force "
                             f"({self.tol_force}) or None")
        if int(self.stall_steps) < 1:
            raise ValueError(f"LoadStep '{self.name}'.stall_steps = {self.stall_steps}: expected an integer >= 1")


@dataclass
class StepResult:
    """A converged step: solver statistics and host copies of the fields (units: mm, N, N mm, mJ, s)."""

    name: str
    n_steps: int
    time: float
    residual: float
    disp_change: float
    kinetic_energy: float
    internal_energy: float
    wall_s: float
    u: np.ndarray
    reactions: np.ndarray
    body: dict = field(default_factory=dict)
    spring_force: np.ndarray = field(default_factory=lambda: np.zeros(0))
    damping_c: float = 0.0
    dt: float = 0.0
    contact: dict = field(default_factory=dict)
    converged: bool = True
    energy_rise: float = 0.0  # the divergence test's margin used: its larger ratio is 1 at the limit (ENERGY_RISE)

    @property
    def ke_ie_ratio(self) -> float:
        return self.kinetic_energy / self.internal_energy if self.internal_energy > 0 else 0.0


def _stalled(history: list[tuple[int, float]], it: int, window: int) -> bool:
    """Whether the median residual of the last ``window`` increments is not 5 % below the median of
    the ``window`` before them (False until the checks span two windows)."""
    if not history or it - history[0][0] < 2 * window:
        return False
    recent = [r for i, r in history if i > it - window]
    before = [r for i, r in history if it - 2 * window < i <= it - window]
    return bool(before and np.median(recent) >= 0.95 * np.median(before))


class _EnergyBalance:
    """The divergence test of :data:`ENERGY_RISE` over one step: ``check`` at each convergence
    check with the free kinetic energy, the internal energy and a :meth:`Solver._work_sample`."""

    def __init__(self, h0: float, sample, load_bound: float):
        self.h0, self.sample, self.work = h0, sample, 0.0
        self.bound = h0 + load_bound if load_bound > 0 else np.inf  # no applied load: no bound, no test
        self.n_over, self.margin = 0, -np.inf  # consecutive checks over the limit; largest margin (1: at it)

    def check(self, ke: float, ie: float, sample) -> str | None:
        """Add the work since the last check; a description of the blow-up if the test trips, else None."""
        self.work += Solver._work(self.sample, sample)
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


class Solver:
    """Damped central-difference integrator that relaxes a :class:`Model` through load steps."""

    def __init__(self, model, damping=None, timer=None):
        # timer: an optional tiknee.solver.profile.PhaseTimer that times every phase of an
        # increment and every convergence check (profiling runs; None in production)
        self.model = model
        self.damping = damping if damping is not None else AdaptiveDamping()
        self.state = State(model.n_nodes)
        self.glob = ti.ndarray(float, N_GLOB)
        self.block_sums = ti.Vector.ndarray(3, float, (model.n_nodes + BLOCK - 1) // BLOCK)
        self.dt = model.dt * self.damping.dt_fraction
        self.dt_history: list[tuple[float, float, float]] = []  # (time, new dt, omega) when dt shrank
        self.time = 0.0
        self.results: list[StepResult] = []
        self._control = model.control()
        for cp in model.contacts:  # a new run starts without contact forces
            cp.sl_lambda.fill(0.0)
            cp.invalidate_grid()
        model.bodies.reset()  # ... and with its rigid bodies at rest in the reference pose
        self._diag = float(np.linalg.norm(np.ptp(np.asarray(model.mesh.nodes), axis=0)))
        own = model.node_body_np == -1
        self._fixed = (model.node_free_np == 0.0) & own[:, None]  # own fixed or prescribed DOFs: reactions
        self._part_own = {}  # part -> its own (not slaved, not tied) nodes, for the net-force test
        for part in model.mesh.blocks:
            ids = model.mesh.part_nodes(part)
            ids = ids[own[ids]]
            if ids.size:
                self._part_own[part] = ids
        self._lam = self._lam_next = 0.0  # load factors of the increment being taken
        self._phases = self._increment_phases()
        if timer is not None:
            self._phases = [(name, timer.wrap(name, call)) for name, call in self._phases]
            for name, method in (("check: energies and inverted elements", "_energies"),
                                 ("check: residual and displacement change (host)", "_measure"),
                                 ("check: stable time step", "_check_time_step"),
                                 ("step end: contact results (host)", "_contact_results"),
                                 ("step end: snapshot (host)", "snapshot")):
                setattr(self, method, timer.wrap(name, getattr(self, method)))

    # -- one increment -------------------------------------------------------------------------
    def _increment_phases(self) -> list[tuple[str, object]]:
        """One increment, term by term and in order, as (name, call) pairs: element and spring
        forces into the slots, contact, the gather into residuals, tie transfer, damping, rigid
        bodies, the central-difference update and the tie placement. Each call reads the solver's
        current dt, load factors and state when it runs."""
        m, s = self.model, self.state
        ser_gather = serial_loop(m.n_nodes, NS_PER_NODE_GATHER)
        ser_update = serial_loop(m.n_nodes, NS_PER_NODE_UPDATE)
        phases = m.internal_force_terms(s.node_u)
        phases += [(f"contact: {cp.name}",
                    lambda cp=cp: cp.update(m.node_X, m.nodes_np, s.node_u, s.node_v, m.node_mass, self.dt, m.slot_f,
                                            m.node_minv)) for cp in m.contacts]
        phases += [
            ("gather: nodal forces, residual, sums",
             lambda: gather_residual(m.n_nodes, self._lam, m.slot_f, m.adj_start, m.adj, s.node_f, s.node_fprev,
                                     s.node_r, s.fext_a, s.fext_b, s.node_v, m.node_mass, m.node_free, m.node_body,
                                     self.block_sums, self.glob, ser_gather)),
            ("ties: residual transfer", lambda: m.ties.transfer(s.node_r)),
            ("damping", lambda: self.damping.update(self.glob, self.dt)),
            ("rigid bodies", lambda: m.bodies.step(m.node_X, s.node_u, s.node_v, s.node_r, m.node_minv, self.dt,
                                                   self._lam, self._lam_next, self.glob)),
            ("node update (central difference)",
             lambda: update_nodes(m.n_nodes, self.dt, self._lam_next, s.node_u, s.node_v, s.node_r, m.node_minv,
                                  m.node_free, m.node_body, s.up_a, s.up_b, self.glob, ser_update)),
            ("ties: placement", lambda: m.ties.place(s.node_u, s.node_v)),
        ]
        return phases

    def _increment(self, lam: float, lam_next: float) -> None:
        self._lam, self._lam_next = lam, lam_next
        for _, call in self._phases:
            call()
        self.time += self.dt

    def _set_control(self, target: Control) -> None:
        for name in ("node_force", "node_u", "body_load", "body_u"):
            arr = getattr(target, name)
            bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
            if bad.size:
                what = "nodes" if name.startswith("node") else "bodies"
                raise ValueError(f"Control.{name} is NaN or infinite at {what} {bad[:10].tolist()} "
                                 f"({bad.size} in all); nothing was run")
        a, s, b = self._control, self.state, self.model.bodies
        s.fext_a.from_numpy(a.node_force)
        s.fext_b.from_numpy(target.node_force)
        s.up_a.from_numpy(a.node_u)
        s.up_b.from_numpy(target.node_u)
        if b.n:
            for fa, fb, va, vb in ((b.load_a, b.load_b, a.body_load, target.body_load),
                                   (b.up_a, b.up_b, a.body_u, target.body_u)):
                fa.from_numpy(va.astype(float))
                fb.from_numpy(vb.astype(float))

    # -- checks --------------------------------------------------------------------------------
    def _energies(self) -> tuple[float, tuple[str, int, float] | None]:
        """Internal energy (mJ) and the worst element (part, index, centre J) if one is NaN or inverted."""
        total, worst = 0.0, None
        for g in self.model.groups:
            total += float(g.energies(self.state.node_u).sum())
            J = g.elem_J.to_numpy()
            bad = np.flatnonzero(~np.isfinite(J))
            k = int(bad[0]) if bad.size else int(np.argmin(J))
            if bad.size or J[k] <= 0.0:
                if worst is None or not np.isfinite(J[k]) or J[k] < worst[2]:
                    worst = (g.part, k, float(J[k]))
        sp = self.model.springs
        if sp.n:
            t = sp.spr_force.to_numpy()[: sp.n]
            k = np.maximum(sp.stiffness, 1e-300)
            total += float(0.5 * np.sum(t * t / k))
        return total, worst

    @staticmethod
    def _norm(a: np.ndarray) -> float:
        # a plain sum, not np.linalg.norm: multithreaded BLAS on a loaded 2-core machine costs ms
        return float(np.sqrt(np.sum(a * a)))

    def _work_sample(self, a: Control, b: Control, lam: float, host: dict,
                     body: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The energy balance's sample at load factor lam between Controls a and b, from the host
        copies of the state (``State.to_numpy``) and the bodies (``BodyData.to_numpy``): nodal
        displacements u and the forces on them (applied plus reactions at fixed and prescribed
        DOFs), the bodies' motion q (B, 6: displacement, rotation vector) and the forces on it
        (applied plus reactions on held DOFs)."""
        m = self.model
        u, r = host["u"], host["residual"]
        f = a.node_force + lam * (b.node_force - a.node_force) + np.where(self._fixed, -r, 0.0)
        q = np.hstack([body["u"], body["rotation"]])
        fb = np.zeros_like(q)
        if m.bodies.n:
            free6 = m.bodies.rb_free.to_numpy()[: m.bodies.n]
            fb = a.body_load + lam * (b.body_load - a.body_load) - body["residual"] * (1.0 - free6)
        return u, f, q, fb

    def _load_bound(self, c: Control) -> float:
        """The most work a Control's applied loads could do on a quasi-static step (mJ): each nodal
        and body force's magnitude times the model's diagonal, each body moment's times pi."""
        size = lambda a: float(np.sum(np.sqrt(np.sum(a * a, axis=1))))  # noqa: E731  sum of the vectors' lengths
        return (size(c.node_force) + size(c.body_load[:, :3])) * self._diag + np.pi * size(c.body_load[:, 3:])

    def _slid_residual(self, r: np.ndarray, body: dict) -> np.ndarray:
        """The residual (N) of each slid node along its turned axis (its own DOF), from host copies."""
        b = self.model.bodies
        if not b.slid_nodes.size:
            return np.zeros(0)
        n = np.einsum("nij,nj->ni", body["R"][b.slid_body], b.slid_axis)
        return np.sum(r[b.slid_nodes] * n, axis=1)

    def _kinetic_free(self, v: np.ndarray) -> float:
        """Kinetic energy (mJ) of the free DOFs at nodal velocities v (host): own nodes' free DOFs
        and the bodies' free DOFs. Prescribed motion carries kinetic energy that no force in the
        balance supplies (the prescription moves the mass), so it is left out of the balance."""
        m = self.model
        own = (m.node_body_np == -1)[:, None]
        ke = 0.5 * float(np.sum(m.node_mass_np[:, None] * (v * v) * m.node_free_np * own))
        b = m.bodies
        if b.n:
            free6 = b.rb_free.to_numpy()[: b.n]
            vb, wb = b.rb_v.to_numpy()[: b.n] * free6[:, :3], b.rb_w.to_numpy()[: b.n] * free6[:, 3:]
            R, I0 = b.rb_R.to_numpy()[: b.n], b.rb_I0.to_numpy()[: b.n]
            Iw = np.einsum("bij,bjk,blk,bl->bi", R, I0, R, wb)  # (R I0 R^T) w
            ke += 0.5 * float(np.sum(b.rb_m.to_numpy()[: b.n, None] * vb * vb) + np.sum(wb * Iw))
            if b.slid_nodes.size:  # the slid nodes' own motion along their axes
                ke += 0.5 * float(np.sum(m.node_mass_np[b.slid_nodes] * b.sl_sv.to_numpy()[b.slid_slaves] ** 2))
        return ke

    @staticmethod
    def _work(prev, now) -> float:
        """Work (mJ) between two :meth:`_work_sample` states, by the trapezoidal rule."""
        (u0, f0, q0, g0), (u1, f1, q1, g1) = prev, now
        return 0.5 * float(np.sum((f0 + f1) * (u1 - u0)) + np.sum((g0 + g1) * (q1 - q0)))

    def _where_node(self, n: int) -> str:
        """Node n with the parts, rigid body and springs it belongs to (error messages)."""
        m = self.model
        what = [f"part '{p}'" for p in m.mesh.blocks if np.any(m.mesh.blocks[p].conn == n)]
        b = int(m.node_body_np[n])
        if b >= 0:
            how = "slid on" if np.isin(n, m.bodies.slid_nodes) else "slaved to"
            what.append(f"{how} body '{m.body_names[b]}'")
        sp = m.springs
        if sp.n:
            hit = np.flatnonzero((sp.node_a == n) | (sp.node_b == n))
            what += [f"springs '{name}'" for name, (a, e) in sp.ranges.items() if np.any((hit >= a) & (hit < e))]
        return f"node {n} ({', '.join(what) or 'no element'})"

    def _culprit(self) -> str:
        """The fastest node and the element holding the most strain energy, for divergence messages."""
        v = self.state.node_v.to_numpy()
        speed = np.sqrt(np.sum(v * v, axis=1))
        speed = np.where(np.isfinite(speed), speed, np.inf)
        out = [f"fastest {self._where_node(int(np.argmax(speed)))} at {float(speed.max(initial=0.0)):.4g} mm/s"]
        best = None
        for g in self.model.groups:
            w = g.energies(self.state.node_u)
            w = np.where(np.isfinite(w), w, np.inf)
            if w.size and (best is None or w.max() > best[2]):
                best = (g.part, int(np.argmax(w)), float(w.max()))
        if best is not None:
            out.append(f"most strain energy in part '{best[0]}' element {best[1]} ({best[2]:.4g} mJ)")
        return "; ".join(out)

    def _measure(self, target: Control, u_last: np.ndarray, host: dict | None = None, body: dict | None = None):
        """Residual, moment residual and displacement change, from host copies of the state and
        bodies (taken here if not given)."""
        m = self.model
        host = self.state.to_numpy() if host is None else host
        u, r, f = host["u"], host["residual"], host["f_int"]
        own = m.node_body_np == -1
        reac = np.where(self._fixed, -r, 0.0)
        body = m.bodies.to_numpy() if body is None else body
        free6 = m.bodies.rb_free.to_numpy()[: m.bodies.n] if m.bodies.n else np.zeros((0, 6))
        res_b = body["residual"]
        bf_free = self._norm(res_b[:, :3] * free6[:, :3])
        bm_free = self._norm(res_b[:, 3:] * free6[:, 3:]) if m.bodies.n else 0.0
        # The force scale is the load the model carries (applied forces and reactions); the internal
        # forces set it only when there is neither (a self-equilibrated state), since their norm
        # grows with the mesh and would loosen the test on large models.
        f_scale = max(self._norm(target.node_force), self._norm(reac),
                      self._norm(target.body_load[:, :3]), self._norm(res_b[:, :3] * (1 - free6[:, :3])))
        if f_scale == 0.0:
            f_scale = float(self._norm(f[own]))
        m_scale = max(self._norm(target.body_load[:, 3:]), self._norm(res_b[:, 3:] * (1 - free6[:, 3:])),
                      f_scale * self._diag)
        r_free = r * m.node_free_np  # after the tie transfer, unlike the device sum
        r_own = r_free[own]
        r_slid = self._slid_residual(r, body)
        r_abs = np.sqrt(float(np.sum(r_own * r_own)) + float(np.sum(r_slid * r_slid)) + bf_free ** 2)
        net = max((self._norm(r_free[ids].sum(axis=0)) for ids in self._part_own.values()), default=0.0)
        r_abs = max(r_abs, net)
        residual = r_abs / f_scale if f_scale > 0 else (0.0 if r_abs == 0 else np.inf)
        # every part's net residual moment too: a residual couple (a slowly turning heavy part)
        # has no net force and, spread over many nodes, a small norm
        x = m.nodes_np + u
        net_m = 0.0
        for ids in self._part_own.values():
            xi = x[ids]
            net_m = max(net_m, self._norm(np.cross(xi - xi.mean(axis=0), r_free[ids]).sum(axis=0)))
        bm_free = max(bm_free, net_m)
        m_res = bm_free / m_scale if m_scale > 0 else (0.0 if bm_free == 0 else np.inf)
        umax = float(np.abs(u).max(initial=0.0))
        du = float(np.abs(u - u_last).max(initial=0.0))
        disp_change = du / umax if umax > 0 else (0.0 if du == 0 else np.inf)
        return residual, m_res, disp_change, u, reac, body

    # -- the step ------------------------------------------------------------------------------
    def solve_step(self, step: LoadStep, monitor=None) -> StepResult:
        """Ramp to ``step.control`` and relax to equilibrium; raise on divergence or non-convergence.

        ``monitor(increment, residual)`` is called at every convergence check after the ramp (a
        progress display).
        """
        t0 = time.perf_counter()
        self._set_control(step.control)
        self.glob.fill(0.0)
        lam_of = lambda i: (lambda s: s * s * (3.0 - 2.0 * s))(min(i / step.ramp_steps, 1.0))  # noqa: E731
        ke_prev = None
        last = None  # the last measured (residual, moment residual, displacement change)
        history: list[tuple[int, float]] = []  # (increment, residual) of each check after the ramp: the stall test
        n_hold = 0  # checks at full load
        start = self._control
        host, body = self.state.to_numpy(), self.model.bodies.to_numpy()
        u_last = host["u"]
        balance = _EnergyBalance(self._energies()[0] + self._kinetic_free(host["v"]),
                                 self._work_sample(start, step.control, 0.0, host, body),
                                 max(self._load_bound(start), self._load_bound(step.control)))
        for it in range(step.max_steps):
            self._increment(lam_of(it), lam_of(it + 1))
            if (it + 1) % step.check_every:
                continue
            if it + 1 >= step.ramp_steps:
                n_hold += 1
                if n_hold % 100 == 1:  # at full load, the most deformed, then every 100 checks
                    self._check_time_step()
            ke = float(self.glob[G_KE])
            ie, worst = self._energies()
            if not np.isfinite(ke) or not np.isfinite(float(self.glob[G_R2])) or worst is not None:
                where = (f"worst element: part '{worst[0]}' element {worst[1]} (J = {worst[2]:.4g})"
                         if worst else f"no element is inverted; {self._culprit()}")
                raise DivergenceError(
                    f"step '{step.name}' diverged at increment {it + 1}, time {self.time:.6g} s: kinetic energy "
                    f"{ke:.4g} mJ, internal energy {ie:.4g} mJ; {where}. Time step {self.dt:.4g} s "
                    f"({self.model.time_step.controlling}); {len(self.results)} converged steps are kept.",
                    self.results)
            ke_prev = ke
            host, body = self.state.to_numpy(), self.model.bodies.to_numpy()  # one host copy per check
            now = self._work_sample(start, step.control, lam_of(it + 1), host, body)
            blow_up = balance.check(self._kinetic_free(host["v"]), ie, now)
            if blow_up:
                raise DivergenceError(
                    f"step '{step.name}' diverged at increment {it + 1}, time {self.time:.6g} s: energy blow-up, "
                    f"{blow_up}; {self._culprit()}. Time step {self.dt:.4g} s ({self.model.time_step.controlling}); "
                    f"{len(self.results)} converged steps are kept.", self.results)
            if it + 1 < step.ramp_steps:
                u_last = now[0]
                continue
            residual, m_res, disp_change, u, reac, body = self._measure(step.control, u_last, host, body)
            last = (residual, m_res, disp_change)
            if monitor is not None:
                monitor(it + 1, max(residual, m_res))
            u_last = u
            worst = max(residual, m_res)
            converged = residual <= step.tol_force and m_res <= step.tol_force and disp_change <= step.tol_disp
            stalled = False
            if step.accept_force is not None:
                history.append((it, worst))
                stalled = worst <= step.accept_force and _stalled(history, it, step.stall_steps)
            if converged or stalled:
                spr = self.model.springs
                result = StepResult(step.name, it + 1, self.time, max(residual, m_res), disp_change, ke_prev, ie,
                                    time.perf_counter() - t0, u, reac, body,
                                    spr.spr_force.to_numpy()[: spr.n], float(self.glob[G_C]), self.dt,
                                    self._contact_results(u), converged, balance.margin)
                self._control = step.control.copy()
                self.results.append(result)
                return result
        residual, m_res, disp_change = last if last is not None else self._measure(step.control, u_last)[:3]
        host = self.state.to_numpy()
        r = host["residual"] * self.model.node_free_np * (self.model.node_body_np == -1)[:, None]  # own free DOFs
        r2 = np.sum(r * r, axis=1)
        r2[self.model.bodies.slid_nodes] = self._slid_residual(host["residual"], self.model.bodies.to_numpy()) ** 2
        u2 = np.sum(host["u"] * host["u"], axis=1)
        raise NotConvergedError(
            f"step '{step.name}' did not converge in {step.max_steps} increments: residual {residual:.3g} "
            f"(moment {m_res:.3g}, tolerance {step.tol_force:.3g}), displacement change {disp_change:.3g} "
            f"(tolerance {step.tol_disp:.3g}); largest nodal residual {np.sqrt(r2.max(initial=0.0)):.4g} N at "
            f"{self._where_node(int(np.argmax(r2)))}, largest displacement {np.sqrt(u2.max(initial=0.0)):.4g} mm at "
            f"{self._where_node(int(np.argmax(u2)))} (a displacement that keeps growing is a mechanism: a part or "
            f"body without enough supports); {len(self.results)} converged steps are kept.", self.results)

    def _check_time_step(self) -> None:
        """Re-estimate the largest frequency at the current deformation and shorten dt if it grew.

        Stiffening laws (neo-Hookean near incompressibility, stretched ligaments) raise omega_max
        above its reference value; a step that was stable at the start would then oscillate
        without converging. The power iteration is linearised about the current displacements.
        """
        m = self.model
        u = self.state.node_u.to_numpy()
        f0 = m.constrained_force_np(u)
        omega, _ = max_frequency(lambda du: m.constrained_force_np(u + du) - f0, m.node_mass_np,
                                 m.node_free_np, m.power_iteration_scale, iterations=60, rtol=1e-4)
        dt_max = m.time_step.safety * 2.0 / omega * self.damping.dt_fraction if omega > 0 else self.dt
        if dt_max < self.dt:
            self.dt_history.append((self.time, dt_max, omega))
            self.dt = dt_max

    def _contact_results(self, u: np.ndarray) -> dict:
        if not self.model.contacts:
            return {}
        slot = self.model.slot_f.to_numpy()
        return {p.name: p.result(self.model.nodes_np, u, slot) for p in self.model.contacts}

    def set_initial_state(self, u: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Start from displacements u (n, 3) mm and half-step velocities v (n, 3) mm/s."""
        if u is not None:
            self.state.node_u.from_numpy(np.ascontiguousarray(u, dtype=float))
        if v is not None:
            self.state.node_v.from_numpy(np.ascontiguousarray(v, dtype=float))

    # -- restart --------------------------------------------------------------------------------
    _STATE_FIELDS = ("node_u", "node_v", "node_f", "node_fprev", "node_r")
    _BODY_FIELDS = ("rb_u", "rb_v", "rb_w", "rb_R")

    def snapshot(self) -> dict[str, np.ndarray]:
        """Everything a later step depends on, as host arrays (for checkpoints and branches).

        The contact grids are marked for a rebuild, here and in :meth:`restore`, so a run restored
        from a snapshot and the run that took it continue bitwise identically.
        """
        out = {f"state/{k}": getattr(self.state, k).to_numpy() for k in self._STATE_FIELDS}
        b = self.model.bodies
        if b.n:
            out.update({f"body/{k}": getattr(b, k).to_numpy()[: b.n] for k in self._BODY_FIELDS})
        for i, cp in enumerate(self.model.contacts):
            out[f"contact/{i}/lambda"] = cp.sl_lambda.to_numpy()
            cp.invalidate_grid()
        c = self._control
        out.update({"control/node_force": c.node_force.copy(), "control/node_u": c.node_u.copy(),
                    "control/body_load": c.body_load.copy(), "control/body_u": c.body_u.copy(),
                    "clock": np.array([self.time, self.dt])})
        return out

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        """Return to a :meth:`snapshot` (of this model)."""
        try:
            for k in self._STATE_FIELDS:
                getattr(self.state, k).from_numpy(np.ascontiguousarray(snap[f"state/{k}"], dtype=float))
            b = self.model.bodies
            if b.n:
                for k in self._BODY_FIELDS:
                    arr = getattr(b, k)
                    full = arr.to_numpy()
                    full[: b.n] = snap[f"body/{k}"]
                    arr.from_numpy(np.ascontiguousarray(full))
            for i, cp in enumerate(self.model.contacts):
                cp.sl_lambda.from_numpy(np.ascontiguousarray(snap[f"contact/{i}/lambda"], dtype=float))
                cp.invalidate_grid()
            c = self._control
            self._control = Control(np.array(snap["control/node_force"]), np.array(snap["control/node_u"]),
                                    np.array(snap["control/body_load"]), np.array(snap["control/body_u"]),
                                    c.node_sets, c.body_names)
            self.time, self.dt = (float(v) for v in snap["clock"])
        except KeyError as err:
            raise KeyError(f"restore: the snapshot has no {err.args[0]!r}; it was not taken from this model") from None
        if self.model.bodies.n:
            self.model.bodies.place_slaves(self.model.node_X, self.state.node_u, self.state.node_v)

    def advance(self, n_increments: int, probe=None, every: int = 1) -> list:
        """Integrate n increments at the current Control (no ramp, no convergence test).

        ``probe(solver)`` is called every ``every`` increments and its values are returned: for
        transient checks such as free vibration. The damping scheme applies as in a step.
        """
        self._set_control(self._control)
        out = []
        for it in range(n_increments):
            self._increment(1.0, 1.0)
            if probe is not None and (it + 1) % every == 0:
                out.append(probe(self))
        return out

    def internal_energy(self) -> float:
        """Strain energy of all elements and springs (mJ) at the current displacements."""
        return self._energies()[0]

    def run(self, steps, on_step=None) -> list[StepResult]:
        """Solve the steps in order; ``on_step(result)`` is called as each converges (e.g. to write it)."""
        for step in steps:
            result = self.solve_step(step)
            if on_step is not None:
                on_step(result)
        return self.results
