"""Explicit dynamic relaxation to quasi-static equilibrium over a path of load steps.

Each step ramps the loads and prescribed motions smoothly (load factor 3 s^2 - 2 s^3) from the
previous step's Control to its own, then holds them until equilibrium (the tests are in
:mod:`tiknee.solver.convergence`). The Solver reads a constant :class:`~tiknee.solver.model.Model`
and writes its own :class:`~tiknee.solver.state.State`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import diagnostics
from .control import Control
from .convergence import Balance, EnergyBalance, stalled
from .damping import AdaptiveDamping
from .errors import DivergenceError, NotConvergedError
from .kernels import NS_PER_NODE_GATHER, NS_PER_NODE_UPDATE, Sum, gather_residual, residual_sums, update_nodes
from .launch import serial_loop
from .state import ForceBuffers
from .types import real_array
from .timestep import max_frequency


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

    With ``screen_every`` set, the equilibrium test alone is screened every ``screen_every``
    increments after the ramp, between the full checks (from host copies of the displacements,
    residual and internal forces: no energies, no divergence test); a state that passes the screen gets the
    full check at once, which ends the step. The residual of a relaxing model oscillates, and a
    check every ``check_every`` increments sees it pass the tolerance late. The displacement
    change of a screened check is taken since the last regular check (over fewer increments than
    ``check_every``).

    With ``creep_jumps``, the free rigid bodies and the soft tissue between them take secant
    jumps along their creep at the regular checks after the ramp
    (:class:`~tiknee.solver.creep.CreepJump`; a jump that does not lower the residual is undone).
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
    screen_every: int | None = None
    creep_jumps: bool = False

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
        if self.screen_every is not None and int(self.screen_every) < 1:
            raise ValueError(f"LoadStep '{self.name}'.screen_every = {self.screen_every}: expected None or an "
                             "integer >= 1")
        if int(self.stall_steps) < 1:
            raise ValueError(f"LoadStep '{self.name}'.stall_steps = {self.stall_steps}: expected an integer >= 1")

    def in_equilibrium(self, residual: float, m_res: float, disp_change: float) -> bool:
        """Whether measured residual, moment residual and displacement change meet the tolerances."""
        return residual <= self.tol_force and m_res <= self.tol_force and disp_change <= self.tol_disp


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
    elements: dict = field(default_factory=dict)  # part -> ElementGroup.stresses() at the converged state
    creep_jumps: int = 0  # creep jumps kept (LoadStep.creep_jumps)
    creep_undone: int = 0  # and undone (at most one a step)

    @property
    def ke_ie_ratio(self) -> float:
        return self.kinetic_energy / self.internal_energy if self.internal_energy > 0 else 0.0


class Solver:
    """Damped central-difference integrator that relaxes a :class:`Model` through load steps.

    The solver owns a :class:`~tiknee.solver.state.State` of the model (``state``) and the step
    bookkeeping: the clock (``time``, ``dt``), the last step's Control and the results. The model
    is only read, so several solvers may share one.
    """

    def __init__(self, model, damping=None, timer=None):
        # timer: an optional tiknee.solver.profile.PhaseTimer that times every phase of an
        # increment and every convergence check (profiling runs; None in production)
        self.model = model
        self.damping = damping if damping is not None else AdaptiveDamping()
        self.state = model.state()
        self.balance = Balance(model)
        self.dt = model.dt * self.damping.dt_fraction
        self.dt_history: list[tuple[float, float, float]] = []  # (time, new dt, omega) when dt shrank
        self.time = 0.0
        self.results: list[StepResult] = []
        self._control = model.control()
        self._load_factor = self._load_factor_next = 0.0  # of the increment being taken
        self._probe = None  # the stable-step estimate's force buffers (made at its first use)
        self._creep = None  # LoadStep.creep_jumps' CreepJump (made at its first use)
        # the equilibrium screen's two device sums and their loop setting
        self._screen_sums = (real_array(np.zeros(2)), serial_loop(model.n_nodes, NS_PER_NODE_UPDATE))
        self._phases = self._increment_phases()
        if timer is not None:
            self._phases = [(name, timer.wrap(name, call)) for name, call in self._phases]
            for name, method in (("check: energies and inverted elements", "_energies"),
                                 ("check: residual and displacement change (host)", "_measure"),
                                 ("check: stable time step", "_check_time_step"),
                                 ("step end: contact results (host)", "_contact_results"),
                                 ("step end: snapshot (host)", "snapshot")):
                setattr(self, method, timer.wrap(name, getattr(self, method)))

    @property
    def control(self) -> Control:
        """The Control of the last step solved (the start of the next step's ramp)."""
        return self._control

    # -- one increment -------------------------------------------------------------------------
    def _increment_phases(self) -> list[tuple[str, object]]:
        """One increment, term by term and in order, as (name, call) pairs: element and spring
        forces into the slots, contact, the gather into residuals, tie transfer, damping, rigid
        bodies, the central-difference update and the tie placement. Each call reads the solver's
        current dt, load factors and state when it runs."""
        m, s = self.model, self.state
        ser_gather = serial_loop(m.n_nodes, NS_PER_NODE_GATHER)
        ser_update = serial_loop(m.n_nodes, NS_PER_NODE_UPDATE)
        phases = m.internal_force_terms(s.node_u, s)
        phases += [(f"contact: {cp.name}",
                    lambda cp=cp, cs=cs: cp.update(cs, m.node_X, m.nodes_np, s.node_u, s.node_v, m.node_mass, self.dt,
                                                   s.slot_f, m.node_minv)) for cp, cs in zip(m.contacts, s.contacts)]
        phases += [
            ("gather: nodal forces, residual, sums",
             lambda: gather_residual(m.n_nodes, self._load_factor, s.slot_f, m.adj_start, m.adj, s.node_f,
                                     s.node_fprev, s.node_r, s.fext_a, s.fext_b, s.node_v, m.node_mass, m.node_free,
                                     m.node_body, s.block_sums, s.sums, ser_gather)),
            ("ties: residual transfer", lambda: m.ties.transfer(s.node_r)),
            ("damping", lambda: self.damping.update(s.sums, self.dt)),
            ("rigid bodies", lambda: m.bodies.step(s.bodies, m.node_X, s.node_u, s.node_v, s.node_r, m.node_minv,
                                                   self.dt, self._load_factor, self._load_factor_next, s.sums)),
            ("node update (central difference)",
             lambda: update_nodes(m.n_nodes, self.dt, self._load_factor_next, s.node_u, s.node_v, s.node_r,
                                  m.node_minv, m.node_free, m.node_body, s.up_a, s.up_b, s.sums, ser_update)),
            ("ties: placement", lambda: m.ties.place(s.node_u, s.node_v)),
        ]
        return phases

    def _increment(self, load_factor: float, load_factor_next: float) -> None:
        self._load_factor, self._load_factor_next = load_factor, load_factor_next
        for _, call in self._phases:
            call()
        self.time += self.dt

    def _set_control(self, target: Control) -> None:
        """The ramp from the last Control to ``target`` on the device, and target's materials in force."""
        for name in ("node_force", "node_u", "body_load", "body_u"):
            arr = getattr(target, name)
            bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
            if bad.size:
                what = "nodes" if name.startswith("node") else "bodies"
                raise ValueError(f"Control.{name} is NaN or infinite at {what} {bad[:10].tolist()} "
                                 f"({bad.size} in all); nothing was run")
        a, s = self._control, self.state
        s.set_params(self.model, target.materials)
        s.fext_a.from_numpy(a.node_force)
        s.fext_b.from_numpy(target.node_force)
        s.up_a.from_numpy(a.node_u)
        s.up_b.from_numpy(target.node_u)
        b = s.bodies
        if b.n:
            for fa, fb, va, vb in ((b.load_start, b.load_end, a.body_load, target.body_load),
                                   (b.u_start, b.u_end, a.body_u, target.body_u)):
                fa.from_numpy(va.astype(float))
                fb.from_numpy(vb.astype(float))

    # -- checks --------------------------------------------------------------------------------
    def _energies(self) -> tuple[float, tuple[str, int, float] | None]:
        """Internal energy (mJ) and the worst element (part, index, centre J) if one is NaN or inverted."""
        s = self.state
        total, worst = 0.0, None
        for i, g in enumerate(self.model.groups):
            total += float(g.energies(s.node_u, s.scratch[i], s.params[i]).sum())
            J = s.scratch[i][1].to_numpy()
            bad = np.flatnonzero(~np.isfinite(J))
            k = int(bad[0]) if bad.size else int(np.argmin(J))
            if bad.size or J[k] <= 0.0:
                if worst is None or not np.isfinite(J[k]) or J[k] < worst[2]:
                    worst = (g.part, k, float(J[k]))
        sp = self.model.springs
        if sp.n:
            t = s.spring_force.to_numpy()[: sp.n]
            k = np.maximum(sp.stiffness, 1e-300)
            total += float(0.5 * np.sum(t * t / k))
        return total, worst

    def _measure(self, target: Control, u_last: np.ndarray, host: dict | None = None, body: dict | None = None):
        """Residual, moment residual, displacement change, u and reactions, from host copies of the
        state and bodies (taken here if not given)."""
        host = self.state.to_numpy() if host is None else host
        body = self.state.bodies.to_numpy() if body is None else body
        return self.balance.measure(target, u_last, host, body)

    # -- the step ------------------------------------------------------------------------------
    def solve_step(self, step: LoadStep, monitor=None) -> StepResult:
        """Ramp to ``step.control`` and relax to equilibrium; raise on divergence or non-convergence.

        ``monitor(increment, residual)`` is called at every convergence check after the ramp (a
        progress display).
        """
        t0 = time.perf_counter()
        s, bal = self.state, self.balance
        self._set_control(step.control)
        s.sums.fill(0.0)
        lf_of = lambda i: (lambda x: x * x * (3.0 - 2.0 * x))(min(i / step.ramp_steps, 1.0))  # noqa: E731
        ke_prev = None
        last = None  # the last measured (residual, moment residual, displacement change)
        history: list[tuple[int, float]] = []  # (increment, residual) of each check after the ramp: the stall test
        n_hold = 0  # checks at full load
        start = self._control
        host, body = s.to_numpy(), s.bodies.to_numpy()
        u_last = host["u"]
        energy = EnergyBalance(self._energies()[0] + bal.kinetic_free(host["v"], s.bodies),
                               bal.work_sample(start, step.control, 0.0, host, body),
                               max(bal.load_bound(start), bal.load_bound(step.control)))
        screen = step.screen_every
        creep = self._creep_jump() if step.creep_jumps else None
        if creep is not None:
            creep.start()
        for it in range(step.max_steps):
            self._increment(lf_of(it), lf_of(it + 1))
            regular = (it + 1) % step.check_every == 0
            if not regular and (screen is None or (it + 1) % screen or it + 1 < step.ramp_steps
                                or not self._screen(step, u_last)):
                continue
            if regular and it + 1 >= step.ramp_steps:
                n_hold += 1
                if n_hold % 100 == 1:  # at full load, the most deformed, then every 100 checks
                    self._check_time_step()
            ke = float(s.sums[Sum.KE])
            ie, worst = self._energies()
            if not np.isfinite(ke) or not np.isfinite(float(s.sums[Sum.R2])) or worst is not None:
                where = (f"worst element: part '{worst[0]}' element {worst[1]} (J = {worst[2]:.4g})"
                         if worst else f"no element is inverted; {diagnostics.culprit(self.model, s)}")
                raise DivergenceError(
                    f"step '{step.name}' diverged at increment {it + 1}, time {self.time:.6g} s: kinetic energy "
                    f"{ke:.4g} mJ, internal energy {ie:.4g} mJ; {where}. Time step {self.dt:.4g} s "
                    f"({self.model.time_step.controlling}); {len(self.results)} converged steps are kept.",
                    self.results)
            ke_prev = ke
            host, body = s.to_numpy(), s.bodies.to_numpy()  # one host copy per check
            now = bal.work_sample(start, step.control, lf_of(it + 1), host, body)
            blow_up = energy.check(bal.kinetic_free(host["v"], s.bodies), ie, now)
            if blow_up:
                raise DivergenceError(
                    f"step '{step.name}' diverged at increment {it + 1}, time {self.time:.6g} s: energy blow-up, "
                    f"{blow_up}; {diagnostics.culprit(self.model, s)}. Time step {self.dt:.4g} s "
                    f"({self.model.time_step.controlling}); {len(self.results)} converged steps are kept.",
                    self.results)
            if it + 1 < step.ramp_steps:
                u_last = now[0]
                continue
            residual, m_res, disp_change, u, reac = self._measure(step.control, u_last, host, body)
            last = (residual, m_res, disp_change)
            if monitor is not None:
                monitor(it + 1, max(residual, m_res))
            if regular:
                u_last = u
            worst = max(residual, m_res)
            converged = step.in_equilibrium(residual, m_res, disp_change)
            is_stalled = False
            if step.accept_force is not None:
                history.append((it, worst))
                is_stalled = worst <= step.accept_force and stalled(history, it, step.stall_steps)
            if converged or is_stalled:
                spr = self.model.springs
                result = StepResult(
                    name=step.name, n_steps=it + 1, time=self.time, residual=max(residual, m_res),
                    disp_change=disp_change, kinetic_energy=ke_prev, internal_energy=ie,
                    wall_s=time.perf_counter() - t0, u=u, reactions=reac, body=body,
                    spring_force=s.spring_force.to_numpy()[: spr.n], damping_c=float(s.sums[Sum.C]), dt=self.dt,
                    contact=self._contact_results(u), converged=converged, energy_rise=energy.margin,
                    elements=self.element_fields(),
                    creep_jumps=0 if creep is None else creep.jumps - creep.undone,
                    creep_undone=0 if creep is None else creep.undone)
                self._control = step.control.copy()
                self.results.append(result)
                return result
            if creep is not None and regular:
                creep.observe(self, it + 1, worst, step.check_every, step.tol_force, host, body)
        residual, m_res, disp_change = last if last is not None else self._measure(step.control, u_last)[:3]
        host = s.to_numpy()
        slid_r = bal.slid_residual(host["residual"], s.bodies.to_numpy())
        raise NotConvergedError(diagnostics.not_converged(self.model, step, (residual, m_res, disp_change), host,
                                                          slid_r ** 2, len(self.results)), self.results)

    def _creep_jump(self):
        """The model's :class:`~tiknee.solver.creep.CreepJump` (its weights made at the first use)."""
        if self._creep is None:
            from .creep import CreepJump
            self._creep = CreepJump(self.model)
        return self._creep

    def _screen(self, step: LoadStep, u_last: np.ndarray) -> bool:
        """Whether the current state passes the equilibrium test (:meth:`Balance.measure`, with the
        displacement change since ``u_last``): first its lower bounds from two sums on the device
        and the bodies' residuals (:meth:`Balance.screen`), then, where they pass, the test itself
        from host copies of u, the residual and the internal forces (no energies)."""
        m, s = self.model, self.state
        out, serial = self._screen_sums
        residual_sums(m.n_nodes, s.node_r, m.node_free, m.node_body, s.block_sums, out, serial)
        sq_free, sq_fixed = out.to_numpy()
        res_b = s.bodies.rb_res.to_numpy() if s.bodies.n else np.zeros((0, 6))
        if max(self.balance.screen(step.control, float(sq_free), float(sq_fixed), res_b)) > step.tol_force:
            return False
        host = {"u": s.node_u.to_numpy(), "residual": s.node_r.to_numpy(), "f_int": s.node_f.to_numpy()}
        return step.in_equilibrium(*self.balance.measure(step.control, u_last, host, s.bodies.to_numpy())[:3])

    def _check_time_step(self) -> None:
        """Re-estimate the largest frequency at the current deformation and shorten dt if it grew.

        Stiffening laws (neo-Hookean near incompressibility, stretched ligaments) raise omega_max
        above its reference value; a step that was stable at the start would then oscillate
        without converging. The estimate (:func:`~tiknee.solver.timestep.max_frequency`) is
        linearised about the current displacements, with the materials in force (the State's).
        It starts from the same seeded vector every time, so a resumed run repeats it bitwise (not
        from the build's top mode: a converged mode holds almost nothing of a mode elsewhere that
        stiffening has raised above it, which is what this check is for).
        """
        m, s = self.model, self.state
        if self._probe is None:  # buffers of its own, with the State's materials in force
            self._probe = ForceBuffers(m, params=s.params)
        # the probe's contact slots as the State's (the gather sums them; they cancel in f - f0), and
        # the State's own slots and spring forces left as the last increment made them
        self._probe.slot_f.copy_from(s.slot_f)
        u = s.node_u.to_numpy()
        f0 = m.constrained_force_np(u, self._probe)
        omega, _ = max_frequency(lambda du: m.constrained_force_np(u + du, self._probe) - f0, m.node_mass_np,
                                 m.node_free_np, m.power_iteration_scale)
        dt_max = m.time_step.safety * 2.0 / omega * self.damping.dt_fraction if omega > 0 else self.dt
        if dt_max < self.dt:
            self.dt_history.append((self.time, dt_max, omega))
            self.dt = dt_max

    def element_fields(self) -> dict[str, dict[str, np.ndarray]]:
        """Per deformable part, its elements' stresses and energy densities at the current
        displacements with the materials in force (:meth:`ElementGroup.stresses`)."""
        s = self.state
        return {g.part: g.stresses(s.node_u, s.params[i]) for i, g in enumerate(self.model.groups)}

    def _contact_results(self, u: np.ndarray) -> dict:
        m, s = self.model, self.state
        if not m.contacts:
            return {}
        slot = s.slot_f.to_numpy()
        return {p.name: p.result(cs, m.nodes_np, u, slot) for p, cs in zip(m.contacts, s.contacts)}

    def set_initial_state(self, u: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Start from displacements u (n, 3) mm and half-step velocities v (n, 3) mm/s (the contact
        grids are rebuilt at the next increment)."""
        if u is not None:
            self.state.node_u.from_numpy(np.ascontiguousarray(u, dtype=float))
            for cs in self.state.contacts:
                cs.invalidate_grid()
        if v is not None:
            self.state.node_v.from_numpy(np.ascontiguousarray(v, dtype=float))

    # -- restart --------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, np.ndarray]:
        """Everything a later step depends on, as host arrays (for checkpoints and branches): the
        State's checkpoint (:meth:`tiknee.solver.state.State.snapshot`, whose docstring gives the
        format), the last step's Control (``control/*``) and the ``clock`` (time, dt)."""
        out = self.state.snapshot()
        c = self._control
        out.update({"control/node_force": c.node_force.copy(), "control/node_u": c.node_u.copy(),
                    "control/body_load": c.body_load.copy(), "control/body_u": c.body_u.copy(),
                    "clock": np.array([self.time, self.dt])})
        return out

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        """Return to a :meth:`snapshot` (of this model). The materials in force come back as kernel
        parameters in the State (``state/params/*``); the restored Control names none, so the next
        step's Control sets any it changes (snapshots older than the parameters keep the State's)."""
        try:
            self.state.restore(snap)
            c = self._control
            self._control = Control(np.array(snap["control/node_force"]), np.array(snap["control/node_u"]),
                                    np.array(snap["control/body_load"]), np.array(snap["control/body_u"]),
                                    c.node_sets, c.body_names)
            self.time, self.dt = (float(v) for v in snap["clock"])
        except KeyError as err:
            raise KeyError(f"restore: the snapshot has no {err.args[0]!r}; it was not taken from this model") from None
        self.model.bodies.place_members(self.state.bodies, self.model.node_X, self.state.node_u, self.state.node_v)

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
