"""The State: what changes every step (nodal fields), and its single device-to-host copy."""

import numpy as np
import taichi as ti


class State:
    """Nodal state arrays, each a vec3 ndarray (n_nodes,).

    node_u : mm, displacement; node_v : mm/s, velocity at the half step; node_f : N, internal
    force; node_fprev : N, internal force of the previous step (adaptive damping); node_r : N,
    residual f_ext - f_int; fext_a / fext_b, up_a / up_b : the step's start and end nodal loads
    and prescribed displacements.
    """

    NAMES = ("node_u", "node_v", "node_f", "node_fprev", "node_r", "fext_a", "fext_b", "up_a", "up_b")

    def __init__(self, n_nodes: int):
        for name in self.NAMES:
            setattr(self, name, ti.Vector.ndarray(3, float, n_nodes))

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Host copies of u, v, f (internal) and r (residual), each (n_nodes, 3)."""
        return {"u": self.node_u.to_numpy(), "v": self.node_v.to_numpy(), "f_int": self.node_f.to_numpy(),
                "residual": self.node_r.to_numpy()}
