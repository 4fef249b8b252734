"""Frictionless node-to-surface contact: device data, broad and narrow phase, forces, outputs.

Each pass has slave nodes (the nodes of a slave surface) and a master surface (triangles; quads
are split along their 0-2 diagonal). Every increment, in parallel over slave nodes:

1. narrow phase: the closest point on the slave's candidate master triangles (Ericson's
   closest point on a triangle), with barycentric weights w; the contact normal n is
   the w-interpolation of the master's area-weighted nodal normals (continuous across facet
   edges; ``smooth_normals=False`` takes the facet normal), and the gap g = (x - x_master) . n,
   < 0 when penetrating;
2. the contact force: a Lagrange multiplier per slave node plus a penalty term,
   mult <- max(0, mult - k_i g), f = max(0, mult - k_p g), with k_i = multiplier_step m / dt^2 and
   k_p = penalty m / dt^2 (m the constraint's effective mass, see the kernel; halved in each
   pass of a two-pass pair, whose passes enforce the same constraint twice). The multiplier is
   the augmented-Lagrangian (Uzawa) update, one iteration per increment: at equilibrium g = 0 on
   every node in contact, so the converged answer has no penetration and depends on neither k.
   The multiplier alone is an integral control of the gap, and an integral control of a mass is
   unstable: on a node whose own stiffness normal to the surface is small ((omega dt)^2 below
   about 0.6) the update grows any perturbation (spectral radius 1.19 at a multiplier step 0.1 with
   no penalty), and the clip at mult = 0 turns that into a contact open-close limit cycle that no
   mass damping removes (it stalled the knee's relaxation at a residual of 0.3-1 % of its load).
   The penalty term adds the proportional part; with the defaults (multiplier step 0.05, penalty 0.25,
   damping 0.2) the linearised update of one node has spectral radius below 0.99 for every
   (omega dt)^2 from 0 to 3.24, the most the default time step allows
   (:func:`contact_step_radius`, tested). Contact damping, c = zeta 2 sqrt((k_i + k_p) m) on the
   normal approach velocity, acts only while the node is pushed (f > 0) and vanishes at
   equilibrium;
3. the master reactions -f w_a reach the master nodes through a per-increment bucket of slaves
   per triangle (integer counts, sorted buckets) and a static node -> (triangle, corner) list, so
   all sums are in a fixed order and results are identical run to run.

Broad phase: a uniform grid over the master surface, each triangle listed in every cell its
bounding box (inflated by the reach, search + 2 margin) touches, and each slave's candidates: the
triangles of its cell within the reach of it (``ContactPass.reach``); both rebuilt only when a
contact node has moved more than margin / 2 since the last build. Each increment updates only the
master triangles and nodes around the candidates. Pressure is a slave node's normal force over its
tributary area (the row sum of the consistent surface mass matrix).
"""

from dataclasses import dataclass, field

import numpy as np
import taichi as ti

from .contact_geometry import boundary_flags, closest_on_triangle, triangles_of
from ..mesh import Surface
from .csr import group_by_key
from .launch import kernel, serial_loop
from .types import INT, REAL, VEC3, int_array, real_array, vec3_array


@dataclass(frozen=True)
class ContactPair:
    """A frictionless contact between surfaces of the mesh.

    Parameters
    ----------
    name : str
    slave, master : surface names (or tuples of names, joined into one surface: one pass over
        several parts costs far less than a pass per part); the slave nodes may not cross the master
    two_pass : also the master surface's nodes against the slave surface: True (all of them,
        symmetric) or "boundary" (only the nodes on the master's free boundary: its edges, the
        only master nodes a one-pass pair leaves free to sink into the slave surface, without
        the redundant interior constraints of a full second pass, which relax slowly)
    multiplier_step : the multiplier step k_i = multiplier_step m / dt^2 (dimensionless, at most 0.25)
    penalty : the penalty (proportional) step k_p = penalty m / dt^2 (dimensionless,
        0 <= penalty <= 0.5); 0 is the plain multiplier update, unstable on weakly held nodes
    damping : zeta, the fraction of critical damping of the contact spring k_i + k_p (0 <= zeta <= 1);
        the defaults are stable for every node stiffness the time step allows, and gains that are
        not are refused (:func:`worst_contact_step_radius`)
    smooth_normals : the contact normal interpolated from area-weighted nodal normals of the
        master surface (True), or the facet normal (False). With facet normals the gap of a slave
        on an edge between two facets jumps as its closest facet switches (measured on the knee:
        -0.003 to +0.011 mm across a 3.5 degree edge), and the node chatters between them
    search : mm, largest distance (gap or penetration) at which a pair is considered
        (default: a quarter of the mean master edge length)
    extension : how far beyond the master surface's free boundary a slave may be and still be in
        contact, as a fraction of the mean master edge (as Abaqus' extension zone, 0.1). A slave
        whose closest master point lies on a boundary edge or vertex, offset from it tangentially
        by t, feels the force scaled by 1 - t / extension (the contact steps too), and none past
        it: beyond the edge no surface holds it, and the force fades without a jump. Without the
        limit (None), a slave beyond the edge is pushed along the edge's nodal normal by a
        surface that is not there, however far out it lies within the search distance
    sub_surfaces : names of surfaces whose nodes are slave nodes: contact totals per sub-surface
    """

    name: str
    slave: str | tuple[str, ...]
    master: str | tuple[str, ...]
    two_pass: bool | str = False
    multiplier_step: float = 0.05
    penalty: float = 0.25
    damping: float = 0.2
    search: float | None = None
    smooth_normals: bool = True
    extension: float | None = 0.1
    sub_surfaces: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not 0.0 < self.multiplier_step <= 0.25:
            raise ValueError(f"ContactPair '{self.name}'.multiplier_step = {self.multiplier_step}: expected 0 < "
                             "multiplier_step <= 0.25 "
                             "(larger steps make the increment unstable)")
        if not 0.0 <= self.penalty <= 0.5:
            raise ValueError(f"ContactPair '{self.name}'.penalty = {self.penalty}: expected 0 <= penalty <= 0.5 "
                             "(a stiffer penalty spring makes the increment unstable)")
        if not 0.0 <= self.damping <= 1.0:
            raise ValueError(f"ContactPair '{self.name}'.damping = {self.damping}: expected 0 <= damping <= 1")
        rho, a = worst_contact_step_radius(self.multiplier_step, self.penalty, self.damping)
        if rho >= 1.0:
            raise ValueError(f"ContactPair '{self.name}': multiplier_step = {self.multiplier_step}, penalty = "
                             f"{self.penalty}, damping = {self.damping} make the contact update unstable (spectral "
                             f"radius {rho:.4f} on a node with (omega dt)^2 = {a:.3g}); the defaults are "
                             "multiplier_step 0.05, penalty 0.25, damping 0.2")
        if self.slave == self.master:
            raise ValueError(f"ContactPair '{self.name}': slave and master are both '{self.slave}'")
        if self.two_pass not in (False, True, "boundary"):
            raise ValueError(f"ContactPair '{self.name}'.two_pass = {self.two_pass!r}: expected False, True or "
                             "'boundary'")
        if self.extension is not None and not self.extension >= 0.0:
            raise ValueError(f"ContactPair '{self.name}'.extension = {self.extension}: expected >= 0 (or None)")


def contact_step_radius(a: float, multiplier_step: float, penalty: float, damping: float,
                        mass_damping: float = 0.0) -> float:
    """Spectral radius of one increment of a slave node in contact, linearised (NumPy).

    The node (mass m, own stiffness normal to the surface K, a = K dt^2 / m) against a fixed
    master, integrated by the solver's damped central difference (``mass_damping`` = c dt) with
    the contact law of :func:`_narrow_phase` while the node stays in contact. State
    (g, v dt, mult dt^2 / m); below 1 every perturbation decays, above 1 it grows.
    """
    h = 0.5 * mass_damping
    cc = 2.0 * damping * np.sqrt(multiplier_step + penalty)  # contact damping c dt / m
    mult_row = np.array([-multiplier_step, 0.0, 1.0])
    f_row = mult_row + np.array([-penalty, -cc, 0.0])
    v_row = (np.array([-a, 1.0 - h, 0.0]) + f_row) / (1.0 + h)
    A = np.array([np.array([1.0, 0.0, 0.0]) + v_row, v_row, mult_row])
    return float(np.max(np.abs(np.linalg.eigvals(A))))


# one thread's time per loop item, float64 (tiknee.solver.launch: small loops run on one thread):
# estimates from the operation counts, not measured kernel by kernel; an error moves only loops near
# the crossover, and both variants give the same results
NS_PER_TRIANGLE = 30  # _triangle_geometry
NS_PER_MASTER_NODE = 40  # _corner_normals, _master_reactions
NS_PER_SLAVE = 600  # _narrow_phase
NS_PER_BUCKET_ITEM = 10  # _bucket, _sort_lists (slaves plus facets)
A_MAX = 0.9 ** 2 * 4.0  # (omega dt)^2 of the stiffest mode at the default time-step safety 0.9


def worst_contact_step_radius(multiplier_step: float, penalty: float, damping: float) -> tuple[float, float]:
    """Largest :func:`contact_step_radius` over node stiffnesses (omega dt)^2 in [0, A_MAX], and where."""
    a_s = np.linspace(0.0, A_MAX, 163)
    r = [contact_step_radius(a, multiplier_step, penalty, damping) for a in a_s]
    k = int(np.argmax(r))
    return float(r[k]), float(a_s[k])


class ContactPass:
    """Constant device data and the kernels of one pass (slave nodes against one master surface);
    what an increment changes is in a :class:`ContactState`."""

    CHECK_EVERY = 8

    def __init__(self, name: str, slave_surface, master_surface, nodes: np.ndarray, spec: ContactPair,
                 slot_offset: int, sub_surfaces: dict, boundary_only: bool = False):
        # boundary_only: the slaves are only the slave surface's free-boundary nodes
        self.name, self.spec = name, spec
        self.gain = 0.5 if spec.two_pass else 1.0  # both passes of a pair push on the same gap
        self.slave_nodes = np.asarray(slave_surface.nodes, dtype=np.int64)
        self.slave_area = slave_surface.node_areas(nodes)
        if boundary_only:
            st = triangles_of(slave_surface)
            on_edge = np.unique(st[(boundary_flags(st) & 2) != 0])
            keep = np.isin(self.slave_nodes, on_edge)
            self.slave_nodes, self.slave_area = self.slave_nodes[keep], self.slave_area[keep]
        tris = triangles_of(master_surface)
        self.master_nodes = np.unique(tris)
        edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
        mean_edge = float(np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1).mean())
        # Candidates per cell grow as (cell + 2 pad)^2 / triangle area, pad = search + margin:
        # a cell of half an edge and a pad of half an edge keep about four per slave node. The
        # search distance need only exceed a node's motion in one increment (quasi-static runs).
        self.search = spec.search if spec.search is not None else 0.25 * mean_edge
        # mm; "no limit" as a finite number, since the kernel takes it as a float every increment
        self.extension = 1e30 if spec.extension is None else spec.extension * mean_edge
        self.tri_edge = ti.Vector.ndarray(3, ti.i32, len(tris))
        self.tri_edge.from_numpy(boundary_flags(tris))
        self.margin = 0.25 * mean_edge
        self.cell = 0.5 * mean_edge
        # Each slave's candidates, listed when the grid is built: the triangles within reach of it
        # then (the cells' triangle boxes are padded by reach, so the slave's cell holds them all).
        # The grid is rebuilt once a check (every CHECK_EVERY increments) finds a node moved more
        # than margin / 2; it counts on no node moving more than a margin before that is seen, the
        # allowance the master nodes always had (the narrow phase once searched the slave's current
        # cell, whose boxes were padded by search + margin). Slave and triangle then close by at most
        # 2 margin: a triangle that comes within search of a slave was within reach of it at the
        # build, so the lists hold every triangle the narrow phase can pick (tested).
        self.reach = self.search + 2.0 * self.margin
        self.cell_pad = self.reach  # the pad of the cells' triangle boxes: the lists need no less
        self.n_slave, self.n_tri, self.n_master = len(self.slave_nodes), len(tris), len(self.master_nodes)
        self.slot_offset = slot_offset
        self.sub_surfaces = {k: np.isin(self.slave_nodes, v) for k, v in sub_surfaces.items()}
        # static master node -> (triangle, corner) adjacency
        self._tri_local = np.searchsorted(self.master_nodes, tris)  # corners as master-node indices
        order, start = group_by_key(self._tri_local.ravel(), self.n_master)
        self.mn_start, self.mn_adj = int_array(start), int_array(order)
        self.tri = ti.Vector.ndarray(3, ti.i32, self.n_tri)
        self.tri.from_numpy(tris.astype(np.int32))
        self.sl_node = int_array(self.slave_nodes)
        self.contact_nodes = np.unique(np.concatenate([self.slave_nodes, self.master_nodes]))
        self.cn = int_array(self.contact_nodes)
        # per-increment loops on one thread where small (tiknee.solver.launch)
        self._serial = {"tri": serial_loop(self.n_tri, NS_PER_TRIANGLE),
                        "master": serial_loop(self.n_master, NS_PER_MASTER_NODE),
                        "slave": serial_loop(self.n_slave, NS_PER_SLAVE),
                        "bucket": serial_loop(self.n_slave + self.n_tri, NS_PER_BUCKET_ITEM)}

    @property
    def n_slots(self) -> int:
        return self.n_slave + self.n_master

    def slot_nodes(self) -> np.ndarray:
        return np.concatenate([self.slave_nodes, self.master_nodes])

    def new_state(self) -> "ContactState":
        return ContactState(self)

    # -- broad phase ---------------------------------------------------------------------------
    def _build_grid(self, cs: "ContactState", X, X_np: np.ndarray, u) -> None:
        x = X_np[self.master_nodes] + u.to_numpy()[self.master_nodes]
        pad = self.cell_pad + self.cell
        lo, hi = x.min(axis=0) - pad, x.max(axis=0) + pad
        h = self.cell
        dims = np.maximum(np.ceil((hi - lo) / h).astype(int), 1)
        while np.prod(dims) > 4_000_000:  # cap the grid's memory on sprawling surfaces
            h *= 1.5
            dims = np.maximum(np.ceil((hi - lo) / h).astype(int), 1)
        cs.grid_origin, cs.grid_h, cs.grid_dims = lo, h, dims
        n_cells = int(np.prod(dims))
        cs.cell_count = int_array(np.zeros(n_cells, np.int64))
        cs.cell_start = int_array(np.zeros(n_cells + 1, np.int64))
        total = _grid_count(self.tri, X, u, cs.cell_count, cs.cell_start, *lo, h, *dims, self.cell_pad)
        cs.cell_items = int_array(np.zeros(max(int(total), 1), np.int64))
        _grid_fill(self.tri, X, u, cs.cell_count, cs.cell_start, cs.cell_items, *lo, h, *dims, self.cell_pad)
        _sort_lists(cs.cell_start, cs.cell_items, False)
        total = _slave_list_count(self.sl_node, X, u, self.tri, cs.cell_start, cs.cell_items, *lo, h, *dims,
                                  self.reach, cs.sl_count, cs.sl_start)
        cs.sl_items = int_array(np.zeros(max(int(total), 1), np.int64))
        _slave_list_fill(self.sl_node, X, u, self.tri, cs.cell_start, cs.cell_items, *lo, h, *dims, self.reach,
                         cs.sl_start, cs.sl_items)
        self._set_active(cs, cs.sl_items.to_numpy()[: int(total)])
        _copy_nodes(self.cn, u, cs.u_build)
        cs.n_builds += 1
        cs.grid_ready = True

    def _set_active(self, cs: "ContactState", candidates: np.ndarray) -> None:
        """The master nodes and triangles an increment must update until the next build: the corners
        of every slave's candidates (their normals and reactions), and the triangles around those
        nodes (whose geometry the normals and the narrow phase read). Every other master node
        carries no slave: its reaction slot is zeroed once, after the build."""
        nodes = np.unique(self._tri_local[candidates])
        active = np.zeros(self.n_master, bool)
        active[nodes] = True
        tris = np.flatnonzero(active[self._tri_local].any(axis=1))
        # an empty set is padded with index 0 (an array of one); update() then launches none of them
        cs.act_node = int_array(nodes if len(nodes) else np.zeros(1, np.int64))
        cs.act_tri = int_array(tris if len(tris) else np.zeros(1, np.int64))
        cs.n_active = (len(nodes), len(tris))

    def update(self, cs: "ContactState", X, X_np, u, v, mass, dt: float, slot, minv) -> None:
        """Detection and contact forces for the current displacements, into the slot array;
        ``minv`` the nodes' inverse masses (0 on nodes that follow a body or a tie)."""
        # The staleness check runs every CHECK_EVERY increments: quasi-static motion per increment
        # (v dt, about 1e-3 mm) is far below the margin / 2 (an eighth of an edge) that the
        # candidate lists allow beyond the check's margin / 2, and a check costs as much as the
        # narrow phase of a small surface. The master slots are zeroed after each build
        # (those of nodes with no slave are not written again until the next): ``slot`` must be
        # the same array at every call.
        cs.since_check += 1
        if cs.grid_ready and cs.since_check >= self.CHECK_EVERY:
            cs.since_check = 0
            _max_moved(self.cn, u, cs.u_build, cs.moved)
            if float(cs.moved[0]) > 0.5 * self.margin:
                cs.grid_ready = False
        if not cs.grid_ready:
            self._build_grid(cs, X, X_np, u)
            _zero_slots(slot, self.slot_offset + self.n_slave, self.n_master)
        ser = self._serial
        active = cs.n_active[0] > 0  # no candidates: no master geometry, normals or reactions to update
        if active:
            _triangle_geometry(cs.act_tri, self.tri, X, u, cs.tri_x, cs.tri_sphere, ser["tri"])
            _corner_normals(cs.act_node, self.mn_start, self.mn_adj, cs.tri_x, cs.tri_cn,
                            1 if self.spec.smooth_normals else 0, ser["master"])
        _narrow_phase(self.sl_node, X, u, v, mass, minv, self.tri, cs.tri_x, cs.tri_cn, cs.tri_sphere, cs.sl_start,
                      cs.sl_items, self.search, self.extension, self.tri_edge,
                      self.gain * self.spec.multiplier_step / (dt * dt), self.gain * self.spec.penalty / (dt * dt),
                      self.spec.damping, cs.mult, cs.fn, cs.gap, cs.facet, cs.w, cs.n, slot, self.slot_offset,
                      ser["slave"])
        _bucket(cs.facet, cs.tri_count, cs.tri_start, cs.bucket, ser["bucket"])
        _sort_lists(cs.tri_start, cs.bucket, ser["bucket"])
        if active:
            _master_reactions(cs.act_node, self.mn_start, self.mn_adj, cs.tri_start, cs.bucket, cs.fn, cs.w, cs.n,
                              slot, self.slot_offset + self.n_slave, ser["master"])

    # -- outputs -------------------------------------------------------------------------------
    def result(self, cs: "ContactState", X_np: np.ndarray, u_np: np.ndarray, slot_np: np.ndarray) -> dict:
        """Per-slave and total contact outputs (N, MPa, mm^2) of a state.

        ``master_force`` (n_master, 3) is the reaction on the master nodes (``master_nodes``).
        """
        fn = cs.fn.to_numpy()
        n = cs.n.to_numpy()
        status = fn > 0.0
        pressure = fn / self.slave_area
        k = int(np.argmax(pressure)) if self.n_slave else 0
        out = {"slave_nodes": self.slave_nodes, "normal_force": fn, "force": fn[:, None] * n, "pressure": pressure,
               "status": status, "gap": cs.gap.to_numpy(), "area": float(self.slave_area[status].sum()),
               "total_normal_force": float(fn.sum()), "total_force": (fn[:, None] * n).sum(axis=0),
               "peak_pressure": float(pressure[k]) if self.n_slave else 0.0,
               "peak_location": X_np[self.slave_nodes[k]] + u_np[self.slave_nodes[k]],
               "peak_node": int(self.slave_nodes[k]), "grid_builds": cs.n_builds,
               "master_nodes": self.master_nodes,
               "master_force": -slot_np[self.slot_offset + self.n_slave: self.slot_offset + self.n_slots]}
        for name, mask in self.sub_surfaces.items():
            out[f"total_normal_force:{name}"] = float(fn[mask].sum())
            out[f"area:{name}"] = float(self.slave_area[mask & status].sum())
            out[f"peak_pressure:{name}"] = float(pressure[mask].max(initial=0.0))
        return out


class ContactState:
    """What an increment changes in one contact pass.

    Per slave: mult (N), the augmented-Lagrangian multiplier, the only part a later increment
    depends on; fn (N), gap (mm), facet (closest master triangle, -1 for none), w (barycentric
    weights), n (contact normal) of the last increment. Per master triangle: tri_x (its current
    vertices), tri_sphere (bounding sphere), tri_cn (corner normals), tri_count / tri_start /
    bucket (its slaves, sorted). The broad-phase grid (cell_count, cell_start, cell_items over
    grid_dims cells of grid_h mm from grid_origin), the slaves' candidates (sl_start, sl_items, in
    ascending order; sl_count scratch), the master nodes and triangles each increment updates
    (act_node, act_tri, their numbers n_active; tri_x, tri_sphere and tri_cn are current only
    there), u_build (the contact nodes' displacements
    at the grid's build), moved (scratch), grid_ready, since_check and n_builds.
    """

    def __init__(self, cp: ContactPass):
        n_slave, n_tri = cp.n_slave, cp.n_tri
        zeros = np.zeros(n_slave)
        self.mult, self.fn, self.gap = real_array(zeros), real_array(zeros), real_array(zeros)
        self.facet = int_array(-np.ones(n_slave, np.int64))
        self.w, self.n = vec3_array(np.zeros((n_slave, 3))), vec3_array(np.zeros((n_slave, 3)))
        self.tri_x = ti.Vector.ndarray(3, float, 3 * n_tri)  # current vertices, 3 per triangle
        self.tri_sphere = ti.Vector.ndarray(4, float, n_tri)  # bounding sphere: centre, radius
        self.tri_cn = ti.Vector.ndarray(3, float, 3 * n_tri)  # nodal normal at each corner
        self.tri_count = int_array(np.zeros(n_tri, np.int64))
        self.tri_start = int_array(np.zeros(n_tri + 1, np.int64))
        self.bucket = int_array(np.zeros(max(n_slave, 1), np.int64))
        self.sl_count = int_array(np.zeros(n_slave, np.int64))
        self.sl_start = int_array(np.zeros(n_slave + 1, np.int64))
        self.sl_items = int_array(np.zeros(1, np.int64))
        self.act_node = self.act_tri = None  # the master nodes and triangles updated (set at each build)
        self.n_active = (0, 0)
        self.u_build = vec3_array(np.zeros((len(cp.contact_nodes), 3)))
        self.moved = real_array(np.zeros(1))
        self.n_builds = 0
        self.invalidate_grid()

    def invalidate_grid(self) -> None:
        """Rebuild the broad-phase grid at the next increment (a new run, or a restored state)."""
        self.grid_ready = False
        self.since_check = 0


def _names(s) -> tuple[str, ...]:
    return (s,) if isinstance(s, str) else tuple(s)


def _joined_surface(mesh, names: tuple[str, ...]):
    """One surface of the facets of several (a surface of one part when there is one name)."""
    surfs = [mesh.surfaces[n] for n in names]
    if len(surfs) == 1:
        return surfs[0]
    kinds = {s.cell_type for s in surfs}
    if len(kinds) > 1:
        raise ValueError(f"contact surfaces {list(names)} mix facet types {sorted(kinds)}; split them into passes")
    return Surface("+".join(names), surfs[0].part, surfs[0].cell_type, np.concatenate([s.facets for s in surfs]))


def contact_passes(spec: ContactPair, mesh, nodes: np.ndarray, slot_offset: int) -> list[ContactPass]:
    """The one or two passes of a pair (master and slave swapped in the second)."""
    for s in _names(spec.slave) + _names(spec.master) + tuple(spec.sub_surfaces):
        if s not in mesh.surfaces:
            raise KeyError(f"ContactPair '{spec.name}': surface '{s}' is not in the mesh; "
                           f"known: {sorted(mesh.surfaces)}")
    subs = {k: mesh.surfaces[k].nodes for k in spec.sub_surfaces}
    slave, master = _joined_surface(mesh, _names(spec.slave)), _joined_surface(mesh, _names(spec.master))
    passes = [ContactPass(spec.name, slave, master, nodes, spec, slot_offset, subs)]
    if spec.two_pass:
        passes.append(ContactPass(spec.name + ":reverse", master, slave, nodes, spec, slot_offset + passes[0].n_slots,
                                  {}, boundary_only=spec.two_pass == "boundary"))
    return passes


@ti.func
def _cell_of(x, ox: float, oy: float, oz: float, h: float, nx: ti.i32, ny: ti.i32, nz: ti.i32):
    i = ti.cast(ti.floor((x[0] - ox) / h), ti.i32)
    j = ti.cast(ti.floor((x[1] - oy) / h), ti.i32)
    k = ti.cast(ti.floor((x[2] - oz) / h), ti.i32)
    return ti.Vector([ti.min(ti.max(i, 0), nx - 1), ti.min(ti.max(j, 0), ny - 1), ti.min(ti.max(k, 0), nz - 1)])


@ti.func
def _tri_cells(tri: ti.template(), X: ti.template(), u: ti.template(), t, ox: float, oy: float, oz: float,
               h: float, nx: ti.i32, ny: ti.i32, nz: ti.i32, pad: float):
    """The range of grid cells (lo, hi, inclusive) touched by triangle t's box inflated by pad."""
    a = X[tri[t][0]] + u[tri[t][0]]
    b = X[tri[t][1]] + u[tri[t][1]]
    c = X[tri[t][2]] + u[tri[t][2]]
    return (_cell_of(ti.min(a, b, c) - pad, ox, oy, oz, h, nx, ny, nz),
            _cell_of(ti.max(a, b, c) + pad, ox, oy, oz, h, nx, ny, nz))


@ti.func
def _exclusive_scan(count: ti.template(), start: ti.template()):
    """start[i] = sum of count[:i] (start has one entry more), in a fixed serial order; zeroes count
    so that it can serve as the fill cursor. Returns the total."""
    total = 0
    ti.loop_config(serialize=True)
    for c in range(count.shape[0]):
        start[c] = total
        total += count[c]
        count[c] = 0
    start[count.shape[0]] = total
    return total


@kernel
def _grid_count(tri: ti.types.ndarray(ndim=1), X: VEC3, u: VEC3, count: INT, start: INT, ox: float, oy: float,
                oz: float, h: float, nx: ti.i32, ny: ti.i32, nz: ti.i32, pad: float) -> ti.i32:
    for c in range(count.shape[0]):
        count[c] = 0
    for t in range(tri.shape[0]):
        lo, hi = _tri_cells(tri, X, u, t, ox, oy, oz, h, nx, ny, nz, pad)
        for i, j, k in ti.ndrange((lo[0], hi[0] + 1), (lo[1], hi[1] + 1), (lo[2], hi[2] + 1)):
            ti.atomic_add(count[(i * ny + j) * nz + k], 1)
    return _exclusive_scan(count, start)


@kernel
def _grid_fill(tri: ti.types.ndarray(ndim=1), X: VEC3, u: VEC3, count: INT, start: INT, items: INT, ox: float,
               oy: float, oz: float, h: float, nx: ti.i32, ny: ti.i32, nz: ti.i32, pad: float):
    for t in range(tri.shape[0]):
        lo, hi = _tri_cells(tri, X, u, t, ox, oy, oz, h, nx, ny, nz, pad)
        for i, j, k in ti.ndrange((lo[0], hi[0] + 1), (lo[1], hi[1] + 1), (lo[2], hi[2] + 1)):
            cell = (i * ny + j) * nz + k
            items[start[cell] + ti.atomic_add(count[cell], 1)] = t


@kernel
def _sort_lists(start: INT, items: INT, serial: ti.template()):
    """Sort each list start[c]..start[c+1] ascending (insertion sort: the lists are short), so the
    order left by the atomic fill does not matter."""
    ti.loop_config(serialize=serial)
    for c in range(start.shape[0] - 1):
        for a in range(start[c] + 1, start[c + 1]):
            key = items[a]
            b = a - 1
            while b >= start[c] and items[b] > key:
                items[b + 1] = items[b]
                b -= 1
            items[b + 1] = key


@kernel
def _copy_nodes(ids: INT, u: VEC3, out: VEC3):
    for j in range(ids.shape[0]):
        out[j] = u[ids[j]]


@kernel
def _max_moved(ids: INT, u: VEC3, u_build: VEC3, out: REAL):
    out[0] = 0.0
    for j in range(ids.shape[0]):
        ti.atomic_max(out[0], (u[ids[j]] - u_build[j]).norm())  # max is order-independent


@kernel
def _zero_slots(slot: VEC3, off: ti.i32, n: ti.i32):
    for j in range(n):
        slot[off + j] = ti.Vector([0.0, 0.0, 0.0])


@kernel
def _triangle_geometry(ids: INT, tri: ti.types.ndarray(ndim=1), X: VEC3, u: VEC3, tri_x: VEC3,
                       sphere: ti.types.ndarray(ndim=1), serial: ti.template()):
    """Current vertices of triangles ``ids``, contiguous per triangle, and a bounding sphere for
    early rejection."""
    ti.loop_config(serialize=serial)
    for q in range(ids.shape[0]):
        t = ids[q]
        a = X[tri[t][0]] + u[tri[t][0]]
        b = X[tri[t][1]] + u[tri[t][1]]
        c = X[tri[t][2]] + u[tri[t][2]]
        tri_x[3 * t] = a
        tri_x[3 * t + 1] = b
        tri_x[3 * t + 2] = c
        m = (a + b + c) / 3.0
        r = ti.sqrt(ti.max((a - m).norm_sqr(), (b - m).norm_sqr(), (c - m).norm_sqr()))
        sphere[t] = ti.Vector([m[0], m[1], m[2], r])


@kernel
def _corner_normals(ids: INT, mn_start: INT, mn_adj: INT, tri_x: VEC3, tri_cn: VEC3, smooth: ti.i32,
                    serial: ti.template()):
    """Each triangle corner's normal: the area-weighted mean of the facet normals around its node
    (smooth), or its own facet's normal, at the master nodes ``ids``. The node lists are in a
    fixed order: deterministic."""
    ti.loop_config(serialize=serial)
    for q in range(ids.shape[0]):
        j = ids[q]
        nj = ti.Vector([0.0, 0.0, 0.0])
        for e in range(mn_start[j], mn_start[j + 1]):
            t = mn_adj[e] // 3
            nt = (tri_x[3 * t + 1] - tri_x[3 * t]).cross(tri_x[3 * t + 2] - tri_x[3 * t])  # |nt| = 2 area
            if smooth:
                nj += nt
            else:
                tri_cn[mn_adj[e]] = nt.normalized()
        if smooth:
            nj = nj.normalized()
            for e in range(mn_start[j], mn_start[j + 1]):
                tri_cn[mn_adj[e]] = nj


@ti.func
def _slave_candidates(sl_node: ti.template(), X: ti.template(), u: ti.template(), tri: ti.template(),
                      start: ti.template(), items: ti.template(), s, ox: float, oy: float, oz: float, h: float,
                      nx: ti.i32, ny: ti.i32, nz: ti.i32, reach: float, out: ti.template(), at):
    """Slave s's candidates: the triangles of its grid cell within ``reach`` of it, in the cell's
    (ascending) order, written to out[at:] when at >= 0; returns their number."""
    i = sl_node[s]
    x = X[i] + u[i]
    cidx = _cell_of(x, ox, oy, oz, h, nx, ny, nz)
    cell = (cidx[0] * ny + cidx[1]) * nz + cidx[2]
    n = 0
    for q in range(start[cell], start[cell + 1]):
        t = items[q]
        a = X[tri[t][0]] + u[tri[t][0]]
        b = X[tri[t][1]] + u[tri[t][1]]
        c = X[tri[t][2]] + u[tri[t][2]]
        w = closest_on_triangle(x, a, b, c)
        d = x - (w[0] * a + w[1] * b + w[2] * c)
        if d.dot(d) <= reach * reach:
            if at >= 0:
                out[at + n] = t
            n += 1
    return n


@kernel
def _slave_list_count(sl_node: INT, X: VEC3, u: VEC3, tri: ti.types.ndarray(ndim=1), start: INT, items: INT,
                      ox: float, oy: float, oz: float, h: float, nx: ti.i32, ny: ti.i32, nz: ti.i32, reach: float,
                      count: INT, sl_start: INT) -> ti.i32:
    for s in range(sl_node.shape[0]):
        count[s] = _slave_candidates(sl_node, X, u, tri, start, items, s, ox, oy, oz, h, nx, ny, nz, reach, count,
                                     -1)
    return _exclusive_scan(count, sl_start)


@kernel
def _slave_list_fill(sl_node: INT, X: VEC3, u: VEC3, tri: ti.types.ndarray(ndim=1), start: INT, items: INT,
                     ox: float, oy: float, oz: float, h: float, nx: ti.i32, ny: ti.i32, nz: ti.i32, reach: float,
                     sl_start: INT, sl_items: INT):
    for s in range(sl_node.shape[0]):
        _slave_candidates(sl_node, X, u, tri, start, items, s, ox, oy, oz, h, nx, ny, nz, reach, sl_items,
                          sl_start[s])


@kernel
def _narrow_phase(sl_node: INT, X: VEC3, u: VEC3, v: VEC3, mass: REAL, minv: REAL, tri: ti.types.ndarray(ndim=1),
                  tri_x: VEC3, tri_cn: VEC3, sphere: ti.types.ndarray(ndim=1), start: INT, items: INT,
                  search: float, extension: float, tri_edge: ti.types.ndarray(ndim=1), mult_step_dt2: float,
                  penalty_dt2: float, zeta: float, mult: REAL, fn: REAL, gap: REAL, facet: INT,
                  w_out: VEC3, n_out: VEC3, slot: VEC3, off: ti.i32, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for s in range(sl_node.shape[0]):
        i = sl_node[s]
        x = X[i] + u[i]
        best = search * search
        best_t = -1
        best_w = ti.Vector([0.0, 0.0, 0.0])
        for q in range(start[s], start[s + 1]):
            t = items[q]
            sp = sphere[t]
            dc = (x - ti.Vector([sp[0], sp[1], sp[2]])).norm() - sp[3]
            if dc <= 0.0 or dc * dc <= best:  # the bounding sphere may hold a closer point
                a = tri_x[3 * t]
                b = tri_x[3 * t + 1]
                c = tri_x[3 * t + 2]
                w = closest_on_triangle(x, a, b, c)
                d = x - (w[0] * a + w[1] * b + w[2] * c)
                d2 = d.dot(d)
                if d2 < best or (d2 == best and best_t >= 0 and t < best_t):
                    best, best_t, best_w = d2, t, w
        f = 0.0
        n = ti.Vector([0.0, 0.0, 0.0])
        g = 0.0
        taper = 1.0
        if best_t >= 0:
            a = tri_x[3 * best_t]
            b = tri_x[3 * best_t + 1]
            c = tri_x[3 * best_t + 2]
            n = (best_w[0] * tri_cn[3 * best_t] + best_w[1] * tri_cn[3 * best_t + 1]
                 + best_w[2] * tri_cn[3 * best_t + 2]).normalized()
            d = x - (best_w[0] * a + best_w[1] * b + best_w[2] * c)
            g = d.dot(n)
            # closest point on the master's free boundary (an edge whose opposite weight is 0, or
            # a vertex, weight 1, on a boundary edge): the slave beyond it by t feels the force
            # scaled by 1 - t / extension, and none past the extension (no surface there)
            flags = tri_edge[best_t]
            on_boundary = False
            for k in ti.static(range(3)):
                if best_w[k] == 0.0 and (flags[k] & 1) != 0:
                    on_boundary = True
                if best_w[k] == 1.0 and (flags[k] & 2) != 0:
                    on_boundary = True
            if on_boundary:
                # the force fades linearly over the extension, so it has no jump where it ends
                taper = 1.0 - (d - g * n).norm() / extension
                if taper <= 0.0:
                    best_t = -1
                    g = 0.0
                    n = ti.Vector([0.0, 0.0, 0.0])
        if best_t >= 0:
            ia, ib, ic = tri[best_t][0], tri[best_t][1], tri[best_t][2]
            # The steps are scaled by the constraint's effective mass m_c = 1 / (1/m_s + sum_a
            # w_a^2 / m_a), the mass of the gap coordinate: the linearised analysis of
            # contact_step_radius then holds for a deformable master as for a fixed one (scaling by
            # m_s made the step twice too large against a master as heavy as the slave).
            # Slaved or rigid-body nodes have minv = 0: their body's mass was raised at build time.
            m_eff = mass[i]
            inv = minv[i] + best_w[0] ** 2 * minv[ia] + best_w[1] ** 2 * minv[ib] + best_w[2] ** 2 * minv[ic]
            if inv > 0.0:
                m_eff = 1.0 / inv
            k_i = taper * mult_step_dt2 * m_eff
            k_p = taper * penalty_dt2 * m_eff
            mult[s] = ti.max(0.0, mult[s] - k_i * g)
            f = taper * ti.max(0.0, mult[s] - k_p * g)
            if f > 0.0:
                vrel = (v[i] - (best_w[0] * v[ia] + best_w[1] * v[ib] + best_w[2] * v[ic])).dot(n)
                f = ti.max(0.0, f - zeta * 2.0 * ti.sqrt((k_i + k_p) * m_eff) * vrel)
        else:
            mult[s] = 0.0
        fn[s] = f
        gap[s] = g
        facet[s] = best_t
        w_out[s] = best_w
        n_out[s] = n
        slot[off + s] = -f * n  # internal-force convention: the slave is pushed out along n


@kernel
def _bucket(facet: INT, count: INT, start: INT, bucket: INT, serial: ti.template()):
    # the slaves of each facet, in any order (_sort_lists orders them); integer atomics
    ti.loop_config(serialize=serial)
    for t in range(count.shape[0]):
        count[t] = 0
    ti.loop_config(serialize=serial)
    for s in range(facet.shape[0]):
        if facet[s] >= 0:
            ti.atomic_add(count[facet[s]], 1)
    _exclusive_scan(count, start)
    ti.loop_config(serialize=serial)
    for s in range(facet.shape[0]):
        if facet[s] >= 0:
            bucket[start[facet[s]] + ti.atomic_add(count[facet[s]], 1)] = s


@kernel
def _master_reactions(ids: INT, mn_start: INT, mn_adj: INT, tri_start: INT, bucket: INT, fn: REAL, w: VEC3,
                      n: VEC3, slot: VEC3, off: ti.i32, serial: ti.template()):
    """The reactions on the master nodes ``ids`` (the others carry no slave)."""
    ti.loop_config(serialize=serial)
    for a in range(ids.shape[0]):
        j = ids[a]
        f = ti.Vector([0.0, 0.0, 0.0])
        for e in range(mn_start[j], mn_start[j + 1]):
            t = mn_adj[e] // 3
            corner = mn_adj[e] % 3
            for q in range(tri_start[t], tri_start[t + 1]):
                s = bucket[q]
                f += w[s][corner] * fn[s] * n[s]
        slot[off + j] = f  # the reaction -f w on the master, as an internal force


def surface_pressure(results: dict, surface, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal contact pressure (MPa) at a surface's nodes from every pass it takes part in.

    Sums, per node, the contact forces it receives as a slave and as a master (the two passes of a
    symmetric pair share the load in no fixed proportion; their sum is what the surface carries),
    projects them on the surface's outward node normals and divides by the tributary areas.
    Returns (surface.nodes, pressure).
    """
    nodes = surface.nodes
    force = np.zeros((len(nodes), 3))
    for r in results.values():
        for ids, f in ((r["slave_nodes"], r["force"]), (r["master_nodes"], r["master_force"])):
            hit = np.isin(ids, nodes)
            np.add.at(force, np.searchsorted(nodes, ids[hit]), f[hit])
    normal = np.zeros((len(nodes), 3))
    np.add.at(normal, np.searchsorted(nodes, surface.facets.ravel()),
              np.repeat(surface.normals(points), surface.facets.shape[1], axis=0))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return nodes, -np.einsum("ij,ij->i", force, normal) / surface.node_areas(points)
