"""The State: everything a solve changes, and its checkpoint format.

A :class:`~tiknee.solver.model.Model` is constant once built; ``model.state()`` makes a State
for it, and a :class:`~tiknee.solver.solver.Solver` reads the Model and writes its own State, so
two solvers on one model do not interfere. A State holds:

- node fields (vec3, n_nodes): node_u (mm) displacement, node_v (mm/s) velocity at the half
  step, node_f (N) internal force, node_fprev (N) internal force of the previous increment
  (adaptive damping), node_r (N) residual f_ext - f_int, and the step's start and end nodal loads
  (fext_a, fext_b) and prescribed displacements (up_a, up_b);
- slot_f (vec3, n_slots): the element, spring and contact force vectors before the gather;
- sums (Sum.N): the increment's totals and the damping scheme's state
  (:class:`~tiknee.solver.kernels.Sum`); block_sums: their per-block partial sums;
- params: per element group, the kernel parameters of the material in force (a step's Control
  may change moduli, not laws); scratch: per group, the energy and centre-J arrays of the checks;
- spring_force (N): the springs' axial forces;
- bodies (:class:`~tiknee.solver.rigid.BodyState`) and contacts (one
  :class:`~tiknee.solver.contact.ContactState` per pass).

Checkpoint format (:meth:`State.snapshot`, host arrays by key): ``state/<node field>`` for
node_u, node_v, node_f, node_fprev, node_r; ``state/params/<part>`` per element group;
``body/<rb_u | rb_v | rb_w | rb_R>`` when the model has rigid bodies; ``contact/<i>/lambda``
(the multipliers of pass i); ``damping/sums``. The solver adds its ``control/*`` arrays and
``clock`` (time, dt): :meth:`tiknee.solver.solver.Solver.snapshot`. Everything else (the
step's ramp ends, the last increment's contact geometry, the broad-phase grids) is rebuilt by
the next increment or step, so a restored run continues bitwise as the run that took it.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

from .kernels import BLOCK, Sum
from .types import real_array


class ForceBuffers:
    """What the internal-force terms write: the slot forces, the material parameters in force, the
    energy scratch and the springs' axial forces, and the displacement and force arrays of the
    host's force products (:meth:`Model.internal_force_np`). A State is one; the model's build
    uses one of its own for the stable-step estimate, before any State exists."""

    def __init__(self, model, params=None):
        # params: the kernel parameters to use (shared, e.g. a State's); None: the reference materials'
        self.slot_f = ti.Vector.ndarray(3, float, max(model.n_slots, 1))
        self.parts = [g.part for g in model.groups]
        self.params = params if params is not None else [real_array(g.kernel_params(g.material))
                                                         for g in model.groups]
        self.scratch = [g.new_scratch() for g in model.groups]
        self.spring_force = model.springs.new_force_array()
        self.product = None  # the (u, f) device arrays of Model.internal_force_np, made on its first call


class State(ForceBuffers):
    """The changing arrays of one solve of a model (see the module docstring)."""

    NODE_FIELDS = ("node_u", "node_v", "node_f", "node_fprev", "node_r", "fext_a", "fext_b", "up_a", "up_b")
    SNAPSHOT_NODE_FIELDS = ("node_u", "node_v", "node_f", "node_fprev", "node_r")

    def __init__(self, model):
        super().__init__(model)
        n = model.n_nodes
        for name in self.NODE_FIELDS:
            setattr(self, name, ti.Vector.ndarray(3, float, n))
        self.sums = ti.ndarray(float, Sum.N)
        self.block_sums = ti.Vector.ndarray(3, float, (n + BLOCK - 1) // BLOCK)
        self.bodies = model.bodies.new_state()
        self.contacts = [cp.new_state() for cp in model.contacts]

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Host copies of u, v, f (internal) and r (residual), each (n_nodes, 3)."""
        return {"u": self.node_u.to_numpy(), "v": self.node_v.to_numpy(), "f_int": self.node_f.to_numpy(),
                "residual": self.node_r.to_numpy()}

    def set_params(self, model, materials) -> None:
        """Put the kernel parameters of ``materials`` (part -> material, the group's law) in force;
        parts not named keep theirs."""
        index = {part: i for i, part in enumerate(self.parts)}
        stray = [part for part in materials if part not in index]
        if stray:
            raise ValueError(f"Control.materials: parts {', '.join(stray)} have no element group (rigid or unknown); "
                             f"the groups are {', '.join(self.parts)}")
        values = {part: model.groups[index[part]].kernel_params(m) for part, m in materials.items()}  # all checked
        for part, v in values.items():
            self.params[index[part]].from_numpy(v)

    def snapshot(self) -> dict[str, np.ndarray]:
        """The checkpoint arrays of this State (format in the module docstring). The contact grids
        are marked for a rebuild, so the run that took it and a run restored from it continue alike."""
        out = {f"state/{k}": getattr(self, k).to_numpy() for k in self.SNAPSHOT_NODE_FIELDS}
        out.update({f"state/params/{part}": p.to_numpy() for part, p in zip(self.parts, self.params)})
        b = self.bodies
        if b.n:
            out.update({f"body/{k}": getattr(b, k).to_numpy() for k in b.MOTION})
        for i, cs in enumerate(self.contacts):
            out[f"contact/{i}/lambda"] = cs.mult.to_numpy()
            cs.invalidate_grid()
        out["damping/sums"] = self.sums.to_numpy()
        return out

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        """Set this State from :meth:`snapshot` arrays (of the same model). Snapshots written before
        the material parameters and sums were kept lack them: the State's own are left."""
        as_float = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
        for k in self.SNAPSHOT_NODE_FIELDS:
            getattr(self, k).from_numpy(as_float(snap[f"state/{k}"]))
        for part, p in zip(self.parts, self.params):
            if f"state/params/{part}" in snap:
                p.from_numpy(as_float(snap[f"state/params/{part}"]))
        b = self.bodies
        if b.n:
            for k in b.MOTION:
                getattr(b, k).from_numpy(as_float(snap[f"body/{k}"]))
        for i, cs in enumerate(self.contacts):
            cs.mult.from_numpy(as_float(snap[f"contact/{i}/lambda"]))
            cs.invalidate_grid()
        if "damping/sums" in snap:
            self.sums.from_numpy(as_float(snap["damping/sums"]))
