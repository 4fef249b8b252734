"""Element-kernel benchmark cases: a box of one cell type and material, a smooth random
displacement field, the device arrays of an update, and a timer of its phases.

Shared by ``scenarios/bench_elements.py`` (updates per second) and ``scenarios/bench_kernel_ab.py``
(A/B timing across checkouts, each with its own copy of this module). Taichi must be
initialised by the caller.
"""

import time  # no "from __future__ import annotations": the dataclass below is read by value
from dataclasses import dataclass

import numpy as np
import taichi as ti

from ..materials import NeoHookean, StVenantKirchhoff, TransverselyIsotropic, circumferential_fibres, element_centroids
from ..mesh import box_hex, box_tet, locality_order
from ..solver.csr import group_by_key
from ..solver.element_group import ElementGroup
from ..solver.kernels import nodal_sum
from ..solver.types import int_array

CELLS = {"T4": ("tetra", box_tet, 6), "H8": ("hexahedron", box_hex, 1), "H8R": ("hexahedron", box_hex, 1)}
FORMULATION = {"H8R": "h8r"}  # cell label -> ElementGroup formulation (others: the cell type's default)
MATERIALS = {
    "neo_hookean": lambda: NeoHookean(E=10.0, nu=0.3, density=1e-9),
    "st_venant": lambda: StVenantKirchhoff(E=10.0, nu=0.3, density=1e-9),
    "trans_iso": lambda: TransverselyIsotropic(density=1e-9),
}
STRAIN = 1e-3
CELL_MM = 1.0
MIN_REPS = 10
FIBRE_AXIS_POINT = np.array([-1.0, -1.0, 0.0])
FIBRE_AXIS_DIR = np.array([0.0, 0.0, 1.0])


def box_shape(n_cells: int) -> tuple[int, int, int]:
    """The near-cubic (nx, ny, nz), nx <= ny <= nz, whose product is closest to n_cells."""
    m = max(1, round(n_cells ** (1.0 / 3.0)))
    rng = range(max(1, m - 2), m + 3)
    return min(((a, b, c) for a in rng for b in rng for c in rng if a <= b <= c),
               key=lambda s: (abs(s[0] * s[1] * s[2] - n_cells), s[2] - s[0]))


@dataclass
class Case:
    """One timed configuration: the element group and the device arrays of an update.

    u, f : vec3 ndarrays (n_nodes,), mm and N; slot : vec3 ndarray (n_slots,), N;
    adj_start : i32 (n_nodes + 1,), adj : i32 (n_slots,), the node -> slot CSR.
    """

    cell: str
    material: str
    shape: tuple[int, int, int]
    n_nodes: int
    group: ElementGroup
    u: object
    slot: object
    f: object
    adj_start: object
    adj: object
    dtype: type  # NumPy twin of the run's default_fp
    node_order: np.ndarray | None = None  # new node id -> generator node id (None: generator order)

    @property
    def n_elem(self) -> int:
        return self.group.n_elem


def make_mesh(cell: str, n_target: int, order: str = "locality"):
    """(mesh, shape, node_order): the box in generator order, or renumbered by
    ``tiknee.mesh.locality_order`` (node_order maps new node ids to the generator's; None for
    the generator order)."""
    _, generate, per_cell = CELLS[cell]
    shape = box_shape(max(1, round(n_target / per_cell)))
    mesh = generate(shape, tuple(CELL_MM * s for s in shape))
    if order == "generator":
        return mesh, shape, None
    ren = locality_order(mesh)
    return ren.mesh, shape, ren.node_order


def build(cell: str = "T4", material: str = "neo_hookean", n_target: int = 1000, seed: int = 0,
          mesh_and_shape=None, order: str = "locality") -> Case:
    """A :class:`Case` of about ``n_target`` elements (Taichi must be initialised by the caller).

    The displacement field is drawn in the generator's node numbering and carried to the
    renumbered nodes, so both orders load the same physical field."""
    mesh, shape, node_order = mesh_and_shape or make_mesh(cell, n_target, order)
    cell_type = CELLS[cell][0]
    conn = np.asarray(mesh.blocks["block"].conn)
    nodes = np.asarray(mesh.nodes, float)
    mat = MATERIALS[material]()
    fibre = (circumferential_fibres(element_centroids(nodes, conn), FIBRE_AXIS_POINT, FIBRE_AXIS_DIR)
             if mat.needs_fibre else None)
    group = ElementGroup("block", cell_type, conn, nodes, mat, slot_offset=0, fibre=fibre,
                         formulation=FORMULATION.get(cell))
    n = nodes.shape[0]
    rng = np.random.default_rng(seed)
    u = ti.Vector.ndarray(3, float, n)
    dtype = u.to_numpy().dtype.type
    u_gen = rng.uniform(-0.5, 0.5, (n, 3)) * STRAIN * CELL_MM
    u.from_numpy((u_gen if node_order is None else u_gen[node_order]).astype(dtype))
    adj, start = group_by_key(conn.ravel(), n)  # node -> slot CSR, as in Model._build_slots
    return Case(cell, material, shape, n, group, u, ti.Vector.ndarray(3, float, group.n_slots),
                ti.Vector.ndarray(3, float, n), int_array(start), int_array(adj), dtype, node_order)


def update(case: Case) -> None:
    case.group.compute_forces(case.u, case.slot)
    nodal_sum(case.slot, case.adj_start, case.adj, case.f)


def timed(fn, reps: int, budget_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-repetition wall times (s) of the two phases of ``fn`` = (phase_a, phase_b), after a warm-up."""
    a, b = fn
    a()
    b()
    ti.sync()
    ta, tb = [], []
    t_start = time.perf_counter()
    while len(ta) < reps and (len(ta) < MIN_REPS or time.perf_counter() - t_start < budget_s):
        t0 = time.perf_counter()
        a()
        ti.sync()
        t1 = time.perf_counter()
        b()
        ti.sync()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return np.array(ta), np.array(tb)
