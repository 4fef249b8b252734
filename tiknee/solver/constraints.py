"""Constraint and interaction specifications (NumPy only); the Model turns them into device data.

Degrees of freedom of a rigid body or coupling reference node: 0, 1, 2 translations (mm) along
x, y, z; 3, 4, 5 rotations (rad) about x, y, z (global axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _check_dofs(owner: str, dofs: tuple[int, ...], n: int) -> None:
    bad = [d for d in dofs if not (0 <= int(d) < n)]
    if bad or len(set(dofs)) != len(dofs):
        raise ValueError(f"{owner}.dofs = {dofs!r}: expected distinct integers in 0..{n - 1}")


@dataclass(frozen=True)
class FixedDofs:
    """Nodes whose listed translational DOFs (0, 1, 2) are fixed or prescribed.

    ``nodes`` is a node-set name of the mesh or an array of node ids. The values are zero unless
    a :class:`~tiknee.solver.control.Control` prescribes others.
    """

    nodes: str | np.ndarray
    dofs: tuple[int, ...] = (0, 1, 2)

    def __post_init__(self) -> None:
        _check_dofs("FixedDofs", tuple(self.dofs), 3)


@dataclass(frozen=True)
class RigidBody:
    """A rigid body (6 DOF) that slaves a part's nodes or a node set to a reference node.

    With ``part`` the part is rigid: its elements carry no strain and its mass, computed from its
    material density, moves with the reference node. ``part`` may be a tuple of part names (a bone
    and the bones fused to it). With ``nodes`` (a node-set name or node ids) it is a kinematic
    coupling, as Abaqus ``*COUPLING, KINEMATIC``: the nodes follow the reference node rigidly and
    loads applied to the reference node reach the mesh through them. Both may be given: the nodes
    of other parts (ligament insertions, meniscal horns) are then slaved to the rigid part.

    Parameters
    ----------
    name : str
    part, nodes : at least one of them
    ref_point : (3,) mm, default the centroid of the slaved nodes
    fixed_dofs : DOFs (0-5) of the reference node that are fixed or prescribed
    ref_mass : tonne, ref_inertia : tonne mm^2 (isotropic), added at the reference node; they
        make a coupling to few or collinear nodes well posed.
    density : tonne/mm^3 for a rigid part without a material.
    slide_nodes : a node-set name or node ids coupled to the body in part only, as Abaqus
        ``*COUPLING, *KINEMATIC`` with DOFs 1-2 in a local system: each follows the body in the
        plane normal to ``slide_axis`` and moves freely, with its own mass, along the axis, which
        turns with the body (a roller support on the body). The body receives only the in-plane
        part of their forces. Slid nodes may carry contact. Not with ``nodes`` of the same ids.
    slide_axis : (3,) the free direction of ``slide_nodes`` in the reference configuration.
    """

    name: str
    part: str | tuple[str, ...] | None = None
    nodes: str | np.ndarray | None = None
    ref_point: tuple[float, float, float] | None = None
    fixed_dofs: tuple[int, ...] = ()
    ref_mass: float = 0.0
    ref_inertia: float = 0.0
    density: float | None = None
    slide_nodes: str | np.ndarray | None = None
    slide_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    @property
    def parts(self) -> tuple[str, ...]:
        """The rigid parts of this body (empty for a pure coupling)."""
        if self.part is None:
            return ()
        return (self.part,) if isinstance(self.part, str) else tuple(self.part)

    def __post_init__(self) -> None:
        if self.part is None and self.nodes is None:
            raise ValueError(f"RigidBody '{self.name}': give part= (rigid parts) or nodes= (a coupling), or both")
        _check_dofs(f"RigidBody '{self.name}'", tuple(self.fixed_dofs), 6)
        if self.ref_mass < 0 or self.ref_inertia < 0:
            raise ValueError(f"RigidBody '{self.name}': ref_mass and ref_inertia must be >= 0")
        axis = np.asarray(self.slide_axis, float)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or not np.linalg.norm(axis) > 0:
            raise ValueError(f"RigidBody '{self.name}'.slide_axis = {self.slide_axis!r}: expected a non-zero 3-vector")


@dataclass(frozen=True)
class Springs:
    """Linear axial springs, node to node or node to a fixed anchor point (ground).

    Parameters
    ----------
    name : str
    nodes_a : (n,) node ids
    nodes_b : (n,) node ids, or None for springs to ground
    anchors : (n, 3) mm ground points (default: the reference positions of nodes_a)
    stiffness : N/mm, scalar or (n,)
    rest_length : mm, scalar or (n,); None means the reference length. A zero rest length makes an
        isotropic spring (force k (x_b - x_a)), the usual node-to-ground spring.
    tension_only : springs push nothing when shorter than their rest length (ligament fibres,
        meniscal attachments).
    """

    name: str
    nodes_a: np.ndarray
    stiffness: float | np.ndarray
    nodes_b: np.ndarray | None = None
    anchors: np.ndarray | None = None
    rest_length: float | np.ndarray | None = None
    tension_only: bool = False

    def __post_init__(self) -> None:
        a = np.asarray(self.nodes_a)
        if a.ndim != 1:
            raise ValueError(f"Springs '{self.name}'.nodes_a has shape {a.shape}; expected (n,)")
        if self.nodes_b is not None and np.asarray(self.nodes_b).shape != a.shape:
            raise ValueError(f"Springs '{self.name}'.nodes_b has shape {np.asarray(self.nodes_b).shape}; "
                             f"expected {a.shape}")
        if self.nodes_b is not None and self.anchors is not None:
            raise ValueError(f"Springs '{self.name}': give nodes_b or anchors, not both")
        k = np.broadcast_to(np.asarray(self.stiffness, float), a.shape)
        if not np.all(np.isfinite(k)) or np.any(k < 0):
            raise ValueError(f"Springs '{self.name}'.stiffness must be finite and >= 0 (N/mm)")


@dataclass(frozen=True)
class Tie:
    """Tie the nodes of a slave surface (or node set) to a master surface of a non-matching mesh.

    Each slave node follows the master nodes, u_s = sum_a T_sa u_a, with weights found once in the
    reference configuration; its mass and residual force pass to the master nodes with the same
    weights (row-sum lumped T^T M T and T^T r).
    Matching meshes are better tied by merging their nodes (:func:`tiknee.mesh.merge_coincident_nodes`).

    Parameters
    ----------
    name : str
    slave : surface or node-set name (surfaces are looked up first)
    master : surface name
    tolerance : mm, the largest distance from a slave node to the master surface
    method : "mortar" (default; dual mortar weights, :mod:`tiknee.solver.mortar`, passes the patch
        test; needs a slave surface) or "node" (each slave node on its closest master point; T^T is
        then not the consistent traction and the patch test fails on non-matching meshes)
    """

    name: str
    slave: str
    master: str
    tolerance: float = 1e-3
    method: str = "mortar"

    def __post_init__(self) -> None:
        if self.method not in ("mortar", "node"):
            raise ValueError(f"Tie '{self.name}'.method = {self.method!r}: expected 'mortar' or 'node'")
        if not self.tolerance >= 0.0:
            raise ValueError(f"Tie '{self.name}'.tolerance = {self.tolerance}: expected >= 0 (mm)")
