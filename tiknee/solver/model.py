"""The Model: everything constant after it is built (connectivity, reference data, masses, constraints)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import taichi as ti

from .constraints import FixedDofs, RigidBody, Springs, Tie
from .contact import ContactPair, contact_passes
from .control import Control
from .csr import group_by_key
from .element_group import ELEMENT_MODULES, ElementGroup
from .rigid import BodyData
from .state import ForceBuffers, State
from .springs import SpringData
from .ties import TieData
from .timestep import ESTIMATE_TOL, TimeStepReport, density_scale_to, element_time_steps, max_frequency
from .types import as_real, int_array, real_array, vec3_array

TARGET_REACHED = 1e-4
"""How close to the mass-scaling target a step counts as reaching it (relative). The largest
frequency is resolved to about 5e-5 (``max_frequency``: ARPACK's tolerance 1e-4 on omega^2), so
rounds that chase a smaller shortfall only chase its scatter (the bonded layer of
``scenarios/verify_hertz.py`` took three such rounds, each within 4e-7 of the target); the step
used stays the estimate's own limit where that is lower, so the margin costs no stability."""

TARGET_ESTIMATE_TOL = 1e-2
"""ARPACK's tolerance for the unscaled model's largest frequency when mass scaling follows it
(``dt_target_factor`` above 1). That estimate only sets the target (the factor times its step),
the elements' first calibration and the report's unscaled step; the step used is the scaled
model's own limit, estimated to :data:`~tiknee.solver.timestep.ESTIMATE_TOL`. A Ritz value never
exceeds the top eigenvalue, so a loose estimate can only lengthen the target a little, never
make the step unstable (docs/benchmarks.md has the measurements)."""


class Model:
    """Constant device data of a finite-element model; build it with :meth:`from_mesh`.

    Nothing here changes during a solve: :meth:`state` makes the arrays a solve changes
    (:class:`~tiknee.solver.state.State`). Node fields (n_nodes): node_X (vec3, mm) reference
    positions; node_mass (tonne) lumped, mass-scaled; node_minv (1/tonne, 0 on nodes that follow a
    body or a tie, except slid ones); node_free (vec3, 1 free / 0 fixed); node_body (i32, the rigid
    body a node is slaved or slid to; -1 if none, -2 if tied to a master surface); the slid nodes
    (``RigidBody.slide_nodes``) are listed in ``bodies`` (BodyData). Force slots: slot_node (NumPy,
    node of each slot), adj_start / adj (CSR node -> slots). Terms: ``groups`` (element groups),
    ``springs``, ``contacts`` (passes), ``ties``, ``bodies``; ``time_step`` reports the step and
    the mass scaling.
    """

    def __init__(self):  # use from_mesh
        self.groups: list[ElementGroup] = []
        self.contacts: list = []

    @classmethod
    def from_mesh(cls, mesh, materials: Mapping[str, object], *, fibres: Mapping[str, np.ndarray] | None = None,
                  fixed: Sequence[FixedDofs] = (), bodies: Sequence[RigidBody] = (),
                  springs: Sequence[Springs] = (), contacts: Sequence[ContactPair] = (), ties: Sequence[Tie] = (),
                  dt_target: float | None = None, dt_target_factor: float | None = None, dt_safety: float = 0.9,
                  validate: bool = True, formulations: Mapping[str, str] | None = None) -> "Model":
        """Build the model.

        Parameters
        ----------
        mesh : tiknee.mesh.Mesh
        materials : part name -> material; every deformable part needs one. A rigid part may
            have one too (its density gives the part's mass).
        fibres : part name -> (n_elem, 3) fibre axes, for transversely isotropic parts.
        fixed, bodies, springs : constraint specifications (:mod:`tiknee.solver.constraints`).
        contacts : frictionless contact pairs (:class:`tiknee.solver.contact.ContactPair`).
        ties : tied interfaces between non-matching meshes (:class:`tiknee.solver.constraints.Tie`).
        dt_target : s, mass-scale elements whose stable step is below it (None: no scaling).
        dt_target_factor : the same, with the target given as a multiple of the unscaled stable step.
        dt_safety : fraction of the element estimate L / c used as the time step.
        formulations : part name -> element formulation: for hexahedra "h8" (F-bar, the default) or
            "h8r" (uniform strain with hourglass control, :mod:`tiknee.solver.hex8r`).
        """
        if validate:
            mesh.validate(interface_nodes=_declared_interface_nodes(mesh, bodies, contacts, ties))
        if not 0.0 < dt_safety <= 1.0:
            raise ValueError(f"dt_safety = {dt_safety}: expected 0 < dt_safety <= 1")
        if dt_target_factor is not None and dt_target is not None:
            raise ValueError("give dt_target or dt_target_factor, not both")
        self = cls()
        self.mesh = mesh
        self.n_nodes = mesh.n_nodes
        self.nodes_np = np.asarray(mesh.nodes, float)
        self.node_X = vec3_array(self.nodes_np)
        rigid_parts = {part: b for b in bodies for part in b.parts}
        _check_parts(mesh, materials, rigid_parts, formulations or {})
        per_part = self._add_element_groups(materials, rigid_parts, dict(fibres or {}), dict(formulations or {}))
        offset = sum(g.n_slots for g in self.groups)  # slots: elements, then springs, then contacts
        self.springs = SpringData(springs, self.nodes_np, offset)
        offset += self.springs.n_slots
        for spec in contacts:
            passes = contact_passes(spec, mesh, self.nodes_np, offset)
            self.contacts += passes
            offset += sum(p.n_slots for p in passes)
        self._build_slots()
        self._rigid_mass = self._rigid_part_mass(materials, rigid_parts)
        self.ties = TieData(ties, mesh, self.nodes_np)
        free = self._free_dofs(fixed)
        node_mass, mass_report = self._time_step_and_mass_scaling(per_part, free, dt_target, dt_target_factor,
                                                                  dt_safety, bodies, rigid_parts)
        node_body = self._add_bodies(bodies, node_mass, free, mass_report)
        self._finish_nodes(node_mass, free, node_body)
        return self

    def state(self) -> State:
        """A new State of this model: at rest, undeformed, with the reference materials."""
        return State(self)

    # -- builders --------------------------------------------------------------------------------
    def _add_element_groups(self, materials, rigid_parts, fibres, formulations) -> dict:
        """One ElementGroup per deformable part, with its elements' stable steps and wave speed:
        part -> (group, dt_e, c)."""
        per_part = {}
        offset = 0
        for part, block in self.mesh.blocks.items():
            if part in rigid_parts:
                continue
            g = ElementGroup(part, block.cell_type, np.asarray(block.conn), self.nodes_np, materials[part], offset,
                             fibres.get(part), formulation=formulations.get(part))
            dt_e, c = element_time_steps(g.ref["length"], materials[part].p_wave_modulus(), materials[part].density)
            per_part[part] = (g, dt_e, c)
            self.groups.append(g)
            offset += g.n_slots
        return per_part

    def _build_slots(self) -> None:
        """Slots (element, spring and contact force vectors) and the node -> slot CSR of the
        deterministic gather."""
        slot_node = [np.asarray(self.mesh.blocks[g.part].conn).ravel() for g in self.groups]
        self.slot_node = np.concatenate(slot_node + [self.springs.slot_nodes()]
                                        + [p.slot_nodes() for p in self.contacts])
        self.n_slots = len(self.slot_node)
        order, start = group_by_key(self.slot_node, self.n_nodes)
        self.adj_start = int_array(start)
        self.adj = int_array(order if len(order) else np.zeros(1, np.int64))

    def _rigid_part_mass(self, materials, rigid_parts) -> np.ndarray:
        """Nodal mass (tonne) of the rigid parts, from their density."""
        m = np.zeros(self.n_nodes)
        for part, spec in rigid_parts.items():
            density = spec.density if spec.density is not None else getattr(materials.get(part), "density", None)
            if density is None:
                raise ValueError(f"rigid part '{part}' (body '{spec.name}') needs density= or a material")
            block = self.mesh.blocks[part]
            vol = ELEMENT_MODULES[block.cell_type].reference_data(self.nodes_np, np.asarray(block.conn))["node_volume"]
            np.add.at(m, np.asarray(block.conn), density * vol)
        return m

    def _free_dofs(self, fixed) -> np.ndarray:
        free = np.ones((self.n_nodes, 3))
        for fx in fixed:
            free[np.ix_(self._node_ids(fx.nodes, "FixedDofs"), list(fx.dofs))] = 0.0
        return free

    def _time_step_and_mass_scaling(self, per_part, free, dt_target, dt_target_factor, dt_safety, bodies,
                                    rigid_parts) -> tuple[np.ndarray, dict]:
        """The stable time step, the mass scaling that reaches ``dt_target`` and the springs' limit;
        sets ``dt``, ``omega_max`` and ``time_step``; returns the lumped nodal mass and the added
        mass per part (the bodies' contact mass joins it later).

        The element estimate L / c ranks the elements; the model's own largest frequency
        (:func:`~tiknee.solver.timestep.max_frequency`, each mass-scaling round started from the
        last round's mode) calibrates it, since L / c is not conservative for fully integrated hexahedra.
        """
        dt_min, ctrl, ctrl_len, ctrl_c = np.inf, "nothing", 0.0, 0.0
        for part, (g, dt_e, c) in per_part.items():
            k = int(np.argmin(dt_e))
            if dt_e[k] < dt_min:
                dt_min, ctrl, ctrl_len, ctrl_c = dt_e[k], f"part '{part}' element {k}", g.ref["length"][k], c
        buffers = ForceBuffers(self)
        factor = {part: np.ones(g.n_elem) for part, (g, _, _) in per_part.items()}
        node_mass = self._lumped_mass(per_part, factor)
        scaling = dt_target_factor is not None and dt_target_factor > 1.0
        omega, mode = self._max_frequency(node_mass, free, buffers,
                                          tol=TARGET_ESTIMATE_TOL if scaling else ESTIMATE_TOL)
        _finite(omega, "the model's")
        dt_stable = dt_safety * 2.0 / omega if omega > 0 else dt_safety * dt_min
        # calibration: the true stable step over the smallest element estimate (1 when nothing vibrates)
        calibration = (2.0 / omega) / dt_min if omega > 0 else 1.0
        top = self._controlling(mode, buffers) if omega > 0 else None
        if top is not None and top[0] == "element":  # length and wave speed of the element named
            g = self.groups[top[1]]
            ctrl, ctrl_len = f"part '{g.part}' element {top[2]}", float(g.ref["length"][top[2]])
            ctrl_c = float(np.sqrt(g.material.p_wave_modulus() / g.material.density))
        elif top is not None:
            ctrl, ctrl_len, ctrl_c = self._spring_name(top[2]), np.nan, np.nan
        dt = dt_stable
        if dt_target_factor is not None:
            dt_target = dt_target_factor * dt_stable
        if dt_target is not None and dt_target > dt_stable:
            # Scale the densities of the elements below the target, check the scaled model's own
            # largest frequency, and scale further where the element estimate was optimistic.
            for _ in range(6):
                factor = {part: density_scale_to(calibration * dt_e, dt_safety, dt_target)
                          for part, (_, dt_e, _) in per_part.items()}
                node_mass = self._lumped_mass(per_part, factor)
                omega, mode = self._max_frequency(node_mass, free, buffers, start=mode)
                _finite(omega, "the mass-scaled model's")
                dt = min(dt_target, dt_safety * 2.0 / omega) if omega > 0 else dt_target
                if dt >= dt_target * (1.0 - TARGET_REACHED):
                    break
                calibration *= dt / dt_target  # compounds: a round that gained nothing can precede one that does
        mass, added, scaled = {}, {}, {}
        for part, (g, _, _) in per_part.items():
            m_e = g.material.density * g.ref["node_volume"]
            mass[part] = float(m_e.sum())
            added[part] = float((m_e * (factor[part][:, None] - 1.0)).sum())
            scaled[part] = int(np.count_nonzero(factor[part] > 1.0))
        for part in rigid_parts:
            mass[part] = float(self._rigid_mass[self.mesh.part_nodes(part)].sum())
        self.omega_max = omega
        dt_s, k = self._spring_time_step(node_mass, bodies)
        if k is not None and dt_safety * dt_s < dt:
            dt = dt_safety * dt_s
            ctrl, ctrl_len, ctrl_c = self._spring_name(k), np.nan, np.nan
            dt_stable = min(dt_stable, dt)
        self.dt = float(dt)
        self.time_step = TimeStepReport(self.dt, float(dt_stable), dt_safety, ctrl, float(ctrl_len),
                                        float(ctrl_c), mass, added, scaled)
        return node_mass, added

    def _spring_time_step(self, node_mass: np.ndarray, bodies) -> tuple[float, int | None]:
        """The springs' own stable step 2 / omega (s) and the spring that sets it (None: no springs).

        Springs are in the frequency estimate; their own limit is kept as a check (and for the report).
        An end on a rigid body or tied to a surface moves with that body's or master's mass, not
        its own (a tied node's own mass has passed to its masters): it adds no 1/m here.
        """
        if not self.springs.n:
            return np.inf, None
        na, nb = self.springs.node_a, self.springs.node_b
        carried = np.zeros(self.n_nodes, bool)
        carried[self.ties.slave] = True
        for spec in bodies:
            for part in spec.parts:
                carried[self.mesh.part_nodes(part)] = True
            if spec.nodes is not None:
                carried[self._node_ids(spec.nodes, spec.name)] = True
        inv_a = np.where(carried[na], 0.0, 1.0 / np.maximum(node_mass[na], 1e-300))
        inv_b = np.where((nb >= 0) & ~carried[np.maximum(nb, 0)],
                         1.0 / np.maximum(node_mass[np.maximum(nb, 0)], 1e-300), 0.0)
        inv_m = inv_a + inv_b
        dt_s = 2.0 / np.sqrt(np.maximum(self.springs.stiffness * inv_m, 1e-300))
        k = int(np.argmin(dt_s))
        return float(dt_s[k]), k

    def _add_bodies(self, bodies, node_mass: np.ndarray, free: np.ndarray, added: dict) -> np.ndarray:
        """The rigid bodies and couplings (``bodies``, ``body_names``); returns node -> body."""
        mesh, nodes, n = self.mesh, self.nodes_np, self.n_nodes
        node_body = -np.ones(n, dtype=np.int64)
        names, members, refs, masses, inertias, rb_free, axes = [], [], [], [], [], [], []
        for b_idx, spec in enumerate(bodies):
            ids = [mesh.part_nodes(part) for part in spec.parts]
            if spec.nodes is not None:
                ids.append(self._node_ids(spec.nodes, spec.name))
            ids = np.unique(np.concatenate(ids))
            slid = np.zeros(0, np.int64)
            if spec.slide_nodes is not None:
                slid = np.unique(self._node_ids(spec.slide_nodes, spec.name))
                both = np.intersect1d(slid, ids)
                if both.size:
                    raise ValueError(f"rigid body '{spec.name}': slide_nodes {both[:10].tolist()} are also fully "
                                     "slaved to it (its part or nodes=); a node is slid or slaved, not both")
                lone = slid[node_mass[slid] <= 0.0]
                if lone.size:
                    raise ValueError(f"rigid body '{spec.name}': slide_nodes {lone[:10].tolist()} have no mass of "
                                     "their own to move along the slide axis (nodes of no deformable element)")
            n_full = ids.size
            ids = np.concatenate([ids, slid])
            taken = ids[node_body[ids] >= 0]
            if taken.size:
                raise ValueError(f"rigid body '{spec.name}': nodes {taken[:10].tolist()} already belong to body "
                                 f"'{names[node_body[taken[0]]]}'; a node can follow one body only")
            clash = ids[(free[ids] == 0.0).any(axis=1)]
            if clash.size:
                raise ValueError(f"rigid body '{spec.name}': nodes {clash[:10].tolist()} also have fixed DOFs; "
                                 "fix the body's reference node instead (fixed_dofs=...)")
            node_body[ids] = b_idx
            ref = nodes[ids].mean(axis=0) if spec.ref_point is None else np.asarray(spec.ref_point, float)
            m = node_mass[ids]
            r0 = nodes[ids] - ref
            I0 = np.einsum("i,ij,ik->jk", m, r0, r0)
            I0 = np.trace(I0) * np.eye(3) - I0 + spec.ref_inertia * np.eye(3)
            eig = np.linalg.eigvalsh(I0)
            if eig.min() <= 1e-10 * max(eig.max(), 1e-300):
                raise ValueError(f"rigid body '{spec.name}': its rotational inertia is singular (nodes collinear or "
                                 "one node); give ref_inertia= (tonne mm^2)")
            total = m.sum() + spec.ref_mass
            if total <= 0.0:
                raise ValueError(f"rigid body '{spec.name}' has no mass; give ref_mass= or densities")
            names.append(spec.name)
            members.append(ids)
            a0 = np.asarray(spec.slide_axis, float)
            a0 = a0 / np.linalg.norm(a0)
            axes.append(np.vstack([np.zeros((n_full, 3)), np.tile(a0, (slid.size, 1))]))
            refs.append(ref)
            masses.append(total)
            inertias.append(I0)
            f6 = np.ones(6)
            f6[list(spec.fixed_dofs)] = 0.0
            rb_free.append(f6)
        self._contact_body_mass(node_mass, names, node_body, masses, inertias, added)
        self.bodies = BodyData(names, members, refs, masses, inertias, rb_free, axes)
        self.body_names = names
        return node_body

    def _finish_nodes(self, node_mass: np.ndarray, free: np.ndarray, node_body: np.ndarray) -> None:
        """Tied slaves marked, every node checked for mass, and the node fields on the device."""
        if self.ties.n:
            bad = self.ties.slave[(node_body[self.ties.slave] >= 0) | (free[self.ties.slave] == 0.0).any(axis=1)]
            if bad.size:
                raise ValueError(f"ties: slave nodes {bad[:10].tolist()} are also fixed or on a rigid body; "
                                 "constrain their master nodes instead")
            node_body[self.ties.slave] = -2  # tied: moved by the tie, not integrated
        unmassed = np.flatnonzero((node_mass <= 0.0) & (node_body == -1))
        if unmassed.size:
            raise ValueError(f"nodes {unmassed[:10].tolist()} ({unmassed.size} in all) have no mass and follow no body")
        self.node_mass_np, self.node_free_np, self.node_body_np = node_mass, free, node_body
        self.node_mass = real_array(node_mass)
        own_mass = (node_body == -1) & (node_mass > 0)
        own_mass[self.bodies.slid_nodes] = True  # a slid node moves with its own mass along its axis (contact
        # and the bodies' step read it)
        self.node_minv = real_array(np.where(own_mass, 1.0 / np.maximum(node_mass, 1e-300), 0.0))
        self.node_free = vec3_array(free)
        self.node_body = int_array(node_body)
        self.bodies.set_r0(self.nodes_np)

    def _contact_body_mass(self, node_mass, names, node_body, masses, inertias, added) -> None:
        """Give a rigid master at least the mass of the slave nodes that can press on it.

        The contact force step k = multiplier_step m_s / dt^2 acts on the body as well; summed over all its
        slaves it stays below the body's own stability limit only if the body is at least as heavy
        as those slave nodes together. Quasi-static answers do not depend on the mass, so the
        missing mass is added (with the inertia scaled alike) and reported, as mass scaling is.
        """
        for p in self.contacts:
            bodies = np.unique(node_body[p.master_nodes])
            need = float(node_mass[p.slave_nodes].sum())
            for b in bodies[bodies >= 0]:
                if masses[b] < need:
                    scale = need / masses[b]
                    inertias[b] = inertias[b] * scale
                    added[f"body '{names[b]}' (contact)"] = (added.get(f"body '{names[b]}' (contact)", 0.0)
                                                             + need - masses[b])
                    masses[b] = need

    def _lumped_mass(self, per_part, factor) -> np.ndarray:
        """Row-sum lumped nodal mass (tonne) with per-element density factors, plus rigid parts' mass."""
        m = self._rigid_mass.copy()
        for part, (g, _, _) in per_part.items():
            np.add.at(m, np.asarray(self.mesh.blocks[part].conn),
                      g.material.density * g.ref["node_volume"] * factor[part][:, None])
        return self.ties.lump_mass(m)

    def internal_force_np(self, u: np.ndarray, buffers: ForceBuffers | None = None) -> np.ndarray:
        """Internal nodal forces (n, 3) N of a displacement field (n, 3) mm, through the device kernels.

        ``buffers`` (a State, or :class:`~tiknee.solver.state.ForceBuffers`) gives the material
        parameters in force and receives the slot forces; None: the reference materials, in
        buffers of this call. The gather sums every slot, the contact slots as the buffers hold
        them (zero in new buffers; in a State, the last increment's, which cancel in a difference).
        """
        from .kernels import nodal_sum
        buffers = ForceBuffers(self) if buffers is None else buffers
        if buffers.product is None:  # kept in the buffers: an estimate takes tens to hundreds of products
            buffers.product = (ti.Vector.ndarray(3, float, self.n_nodes), ti.Vector.ndarray(3, float, self.n_nodes))
        u_dev, f_dev = buffers.product
        u_dev.from_numpy(as_real(u))
        self.compute_internal_forces(u_dev, buffers)
        nodal_sum(buffers.slot_f, self.adj_start, self.adj, f_dev)
        return f_dev.to_numpy()

    def _max_frequency(self, node_mass: np.ndarray, free: np.ndarray, buffers, start=None,
                       tol: float = ESTIMATE_TOL) -> tuple[float, np.ndarray]:
        # the operator is the force difference about the reference state, which carries forces of
        # its own where a part is prestressed (a ligament's reference strain, springs with rest
        # lengths of their own); the branch is taken from the settings, not from f(0), whose
        # round-off need not be exactly zero without a prestress
        # (subtracting 0.0 leaves every force bit as it is)
        prestressed = self.springs.prestressed or any(float(getattr(g.material, "prestrain", 0.0)) != 0.0
                                                      for g in self.groups)
        f0 = self.constrained_force_np(np.zeros((self.n_nodes, 3)), buffers) if prestressed else 0.0
        return max_frequency(lambda u: self.constrained_force_np(u, buffers) - f0, node_mass, free,
                             self.power_iteration_scale, start=start, tol=tol)

    def constrained_force_np(self, u: np.ndarray, buffers: ForceBuffers | None = None) -> np.ndarray:
        """Internal forces as the integrator sees them: tied slaves placed by T, their forces passed
        to the masters by T^T (and zero on the slaves). The operator of the stable-step estimate."""
        t = self.ties
        if not t.n:
            return self.internal_force_np(u, buffers)
        u = u.copy()
        u[t.slave] = t.T @ u
        f = self.internal_force_np(u, buffers)
        f += t.T.T @ f[t.slave]
        f[t.slave] = 0.0
        return f

    @property
    def power_iteration_scale(self) -> float:
        """Displacement size (mm) of the frequency estimate's linearisation: 1e-4 of the smallest element."""
        lengths = np.concatenate([g.ref["length"] for g in self.groups]) if self.groups else np.ones(1)
        return 1e-4 * float(lengths.min())

    def _controlling(self, mode: np.ndarray, buffers: ForceBuffers) -> tuple[str, int, int] | None:
        """The element or spring holding most strain energy in the highest mode, the one that sets
        the time step: ("element", group index, element) or ("spring", -1, spring index); None if
        the mode strains nothing. A spring's energy is 0.5 k (axial stretch)^2, the whole relative
        displacement for a zero-length one."""
        best, where = 0.0, None
        u = vec3_array(np.ascontiguousarray(mode))
        for i, g in enumerate(self.groups):
            e = g.energies(u, buffers.scratch[i], buffers.params[i])
            k = int(np.argmax(e))
            if e[k] > best:
                best, where = float(e[k]), ("element", i, k)
        sp = self.springs
        if sp.n:
            na, nb = sp.node_a, sp.node_b
            du = mode[na] - np.where((nb >= 0)[:, None], mode[np.maximum(nb, 0)], 0.0)
            xa = self.nodes_np[na]
            xb = np.where((nb >= 0)[:, None], self.nodes_np[np.maximum(nb, 0)], sp.spr_anchor.to_numpy())
            d = xb - xa
            length = np.linalg.norm(d, axis=1)
            axial = np.where(length > 0, np.sum(du * d, axis=1) / np.maximum(length, 1e-300),
                             np.linalg.norm(du, axis=1))
            e = 0.5 * sp.stiffness * axial ** 2
            k = int(np.argmax(e))
            if e[k] > best:
                best, where = float(e[k]), ("spring", -1, k)
        return where

    def _spring_name(self, k: int) -> str:
        name = next(nm for nm, (a, b) in self.springs.ranges.items() if a <= k < b)
        return f"spring {k - self.springs.ranges[name][0]} of set '{name}' (mass scaling does not reach springs)"

    def _node_ids(self, nodes, owner: str) -> np.ndarray:
        if isinstance(nodes, str):
            if nodes not in self.mesh.node_sets:
                raise KeyError(f"{owner}: node set '{nodes}' is not in the mesh; known: {sorted(self.mesh.node_sets)}")
            return np.asarray(self.mesh.node_sets[nodes], dtype=np.int64)
        ids = np.asarray(nodes, dtype=np.int64).ravel()
        bad = ids[(ids < 0) | (ids >= self.n_nodes)]
        if bad.size:
            raise IndexError(f"{owner}: node ids {bad[:10].tolist()} out of range 0..{self.n_nodes - 1}")
        return ids

    def control(self) -> Control:
        """A zero Control (no loads, fixed DOFs at zero) to fill for a load step."""
        return Control.zeros(self.n_nodes, self.body_names, self.mesh.node_sets)

    def group(self, part: str) -> ElementGroup:
        for g in self.groups:
            if g.part == part:
                return g
        raise KeyError(f"part '{part}' has no element group (rigid or unknown); "
                       f"groups: {[g.part for g in self.groups]}")

    def internal_force_terms(self, u, buffers: ForceBuffers) -> list[tuple[str, object]]:
        """The element-group and spring force launches into the buffers' slot array, in order, as
        (name, call) pairs (the first terms of the residual; the solver times them one by one)."""
        slot = buffers.slot_f
        terms = [(f"internal forces: {g.part} ({g.formulation})",
                  lambda g=g, p=p: g.compute_forces(u, slot, p)) for g, p in zip(self.groups, buffers.params)]
        if self.springs.n:
            terms.append(("internal forces: springs",
                          lambda: self.springs.compute_forces(self.node_X, u, slot, buffers.spring_force)))
        return terms

    def compute_internal_forces(self, u, buffers: ForceBuffers) -> None:
        """Element and spring forces into the buffers' slot array (the first terms of the residual)."""
        for _, call in self.internal_force_terms(u, buffers):
            call()

    @property
    def n_elements(self) -> int:
        return sum(g.n_elem for g in self.groups)


def _finite(omega: float, whose: str) -> None:
    """Stop the build where a largest-frequency estimate is not finite (its forces are not)."""
    if not np.isfinite(omega):
        raise RuntimeError(f"{whose} largest frequency is not finite: its internal forces at the reference state "
                           "are not")


def _check_parts(mesh, materials, rigid_parts, formulations) -> None:
    """Every part deformable with a material or rigid, and formulations only on deformable parts."""
    unknown = [p for p in list(materials) + list(rigid_parts) if p not in mesh.blocks]
    if unknown:
        raise KeyError(f"parts {unknown} are not in the mesh; its parts are {sorted(mesh.blocks)}")
    missing = [p for p in mesh.blocks if p not in materials and p not in rigid_parts]
    if missing:
        raise KeyError(f"parts {missing} have no material; give materials={{part: material}} or make them rigid")
    stray = sorted(set(formulations) - (set(mesh.blocks) - set(rigid_parts)))
    if stray:
        raise ValueError(f"formulations: parts {stray} are not deformable parts of the mesh; "
                         f"they are {sorted(set(mesh.blocks) - set(rigid_parts))}")


def _declared_interface_nodes(mesh, bodies, contacts, ties) -> np.ndarray:
    """Node ids on the interfaces a model declares: contact and tie surfaces (or tied node sets)
    and the node sets coupled to rigid bodies. Coincident nodes of different parts there are
    meant, so mesh validation does not warn about them."""
    def nodes_of(names) -> list[np.ndarray]:
        out = []
        for name in ((names,) if isinstance(names, str) else tuple(names or ())):
            if name in mesh.surfaces:
                out.append(np.asarray(mesh.surfaces[name].nodes, dtype=np.int64))
            elif name in mesh.node_sets:
                out.append(np.asarray(mesh.node_sets[name], dtype=np.int64))
        return out

    def given(value) -> list[np.ndarray]:
        if value is None:
            return []
        if isinstance(value, str):
            return nodes_of(value)
        return [np.asarray(value, dtype=np.int64).ravel()]

    found: list[np.ndarray] = [np.zeros(0, dtype=np.int64)]
    for pair in contacts:
        found += nodes_of(pair.slave) + nodes_of(pair.master)
    for tie in ties:
        found += nodes_of(tie.slave) + nodes_of(tie.master)
    for body in bodies:
        found += given(body.nodes) + given(body.slide_nodes)
    return np.unique(np.concatenate(found))
