"""Loads and prescribed motions at the end of a load step (NumPy only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Control:
    """The target state of one load step; the solver ramps from the previous step's Control.

    Attributes
    ----------
    node_force : (n_nodes, 3) N, dead nodal loads (including distributed loads lumped to nodes)
    node_u : (n_nodes, 3) mm, values of the fixed DOFs (ignored on free DOFs)
    body_load : (n_bodies, 6) force (N) and moment (N mm) on each reference node
    body_u : (n_bodies, 6) values of fixed reference-node DOFs (mm, rad)
    materials : part name -> material put in force at the step's start (not ramped): new moduli of
        the part's law, e.g. moment-dependent ligament moduli; parts not named keep theirs
    """

    node_force: np.ndarray
    node_u: np.ndarray
    body_load: np.ndarray
    body_u: np.ndarray
    node_sets: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    body_names: list[str] = field(default_factory=list, repr=False)
    materials: dict = field(default_factory=dict)

    @classmethod
    def zeros(cls, n_nodes: int, body_names: list[str], node_sets: dict[str, np.ndarray]) -> "Control":
        nb = len(body_names)
        return cls(np.zeros((n_nodes, 3)), np.zeros((n_nodes, 3)), np.zeros((nb, 6)), np.zeros((nb, 6)),
                   dict(node_sets), list(body_names))

    def copy(self) -> "Control":
        return Control(self.node_force.copy(), self.node_u.copy(), self.body_load.copy(), self.body_u.copy(),
                       self.node_sets, self.body_names, dict(self.materials))

    def _ids(self, nodes: str | np.ndarray) -> np.ndarray:
        if isinstance(nodes, str):
            if nodes not in self.node_sets:
                raise KeyError(f"node set '{nodes}' is not in the mesh; known: {sorted(self.node_sets)}")
            return np.asarray(self.node_sets[nodes])
        ids = np.asarray(nodes, dtype=np.int64).ravel()
        bad = ids[(ids < 0) | (ids >= len(self.node_force))]
        if bad.size:
            raise IndexError(f"node ids {bad[:10].tolist()} out of range 0..{len(self.node_force) - 1}")
        return ids

    def _body(self, name: str) -> int:
        if name not in self.body_names:
            raise KeyError(f"rigid body or coupling '{name}' is not in the model; known: {self.body_names}")
        return self.body_names.index(name)

    def set_force(self, nodes: str | np.ndarray, force: np.ndarray) -> "Control":
        """Set the nodal force (N) on each node: force (3,) or (n, 3)."""
        self.node_force[self._ids(nodes)] = force
        return self

    def add_total_force(self, nodes: str | np.ndarray, total: np.ndarray,
                        weights: np.ndarray | None = None) -> "Control":
        """Spread a total force (3,) N over nodes in proportion to weights (default equal shares)."""
        ids = self._ids(nodes)
        w = np.ones(len(ids)) if weights is None else np.asarray(weights, float)
        np.add.at(self.node_force, ids, np.outer(w / w.sum(), total))
        return self

    def add_traction(self, surface, points: np.ndarray, traction: np.ndarray) -> "Control":
        """Add a uniform dead traction (3,) MPa on a :class:`~tiknee.mesh.Surface`, lumped by tributary area."""
        np.add.at(self.node_force, surface.nodes, np.outer(surface.node_areas(points), traction))
        return self

    def prescribe(self, nodes: str | np.ndarray, dof: int, value: float | np.ndarray) -> "Control":
        """Set the value (mm) of translational DOF ``dof`` on nodes (which must be fixed in the model)."""
        self.node_u[self._ids(nodes), dof] = value
        return self

    def set_body_load(self, name: str, force=(0.0, 0.0, 0.0), moment=(0.0, 0.0, 0.0)) -> "Control":
        """Force (N) and moment (N mm) on a body's reference node, global axes."""
        b = self._body(name)
        self.body_load[b, :3] = force
        self.body_load[b, 3:] = moment
        return self

    def prescribe_body(self, name: str, dof: int, value: float) -> "Control":
        """Value of a fixed reference-node DOF (0-2 mm, 3-5 rad)."""
        self.body_u[self._body(name), dof] = value
        return self
