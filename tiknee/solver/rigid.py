"""Rigid bodies and kinematic couplings: device data and the per-step kernels.

Each body has a reference node at X_ref with translation u_b, rotation R_b, and velocities
(v_b, w_b, spatial). Its slaved nodes sit at X_ref + u_b + R_b r0 with r0 = X - X_ref. Per step,
the residual forces of the slaved nodes and the applied reference-node load give a force and
a moment about the reference node; translation and rotation are integrated by the same damped
central difference as the nodes, with the spatial inertia R I0 R^T. The gyroscopic term w x Iw
is left out: the solver seeks quasi-static equilibrium, where w -> 0. Fixed DOFs of the
reference node follow their prescribed values: translations exactly, rotations through the
rotation vector of R (exact for rotation about one axis, as in a held flexion angle).

Slid nodes (``RigidBody.slide_nodes``) are slaves with an axis a0: they sit at
X_ref + u_b + R_b r0 + s R_b a0, following the body in the plane normal to R_b a0, and their
offset s along it is a DOF of their own, integrated here with the node's own mass and the same
damping from the residual's component along the axis; the body receives the in-plane part of
the residual, its moment taken about the node's actual position. s and its rate are recovered
from the nodal displacement and velocity at each step, so they need no state of their own (a
resumed run restores them with the nodes).
"""

import numpy as np
import taichi as ti

from .kernels import Sum
from .launch import kernel, serial_loop
from .types import INT, MAT3, REAL, VEC3, VEC6, int_array, mat3_array, real_array, vec3_array

NS_PER_BODY_NODE = 10  # one thread's _place_members time per body node, float64, estimated (tiknee.solver.launch)


@ti.func
def skew(w):
    return ti.Matrix([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@ti.func
def rotation_from_vector(phi):
    """Rodrigues' formula: exp(skew(phi)) (3x3)."""
    th = phi.norm()
    R = ti.Matrix.identity(float, 3) + skew(phi)
    if th > 1e-12:
        K = skew(phi / th)
        R = ti.Matrix.identity(float, 3) + ti.sin(th) * K + (1.0 - ti.cos(th)) * (K @ K)
    return R


@ti.func
def vector_from_rotation(R):
    """Rotation vector (3,) of a rotation matrix, for angles below pi."""
    c = ti.max(-1.0, ti.min(1.0, 0.5 * (R.trace() - 1.0)))
    th = ti.acos(c)
    v = 0.5 * ti.Vector([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th > 1e-8:
        v *= th / ti.sin(th)
    return v


@ti.func
def orthonormalise(R):
    c0 = ti.Vector([R[0, 0], R[1, 0], R[2, 0]]).normalized()
    c1 = ti.Vector([R[0, 1], R[1, 1], R[2, 1]])
    c1 = (c1 - c0.dot(c1) * c0).normalized()
    c2 = c0.cross(c1)
    return ti.Matrix.cols([c0, c1, c2])


def rotation_from_vector_np(phi: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`rotation_from_vector` for one rotation vector phi (3,): exp(skew(phi))."""
    th = float(np.linalg.norm(phi))
    if th <= 1e-12:
        return np.eye(3)
    k = np.asarray(phi, float) / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


def rotation_vector_np(R: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`vector_from_rotation` for R (..., 3, 3)."""
    c = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    th = np.arccos(c)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.where(th > 1e-8, th / np.where(th > 1e-8, np.sin(th), 1.0), 1.0)
    return v * s[..., None]


class BodyData:
    """Constant device data of all rigid bodies and couplings of a model (their motion is in
    :class:`BodyState`).

    Arrays: rb_X (B, mm) reference point, rb_m (tonne), rb_I0 (tonne mm^2, about the reference
    point, reference configuration), rb_free (B, 6) 1 free / 0 fixed, rb_start / rb_end ranges of
    the body's nodes; per body node (a node slaved or slid to a body): rbn_node, rbn_body, rbn_r0
    (mm, from the reference point), rbn_axis (unit slide axis, zero on fully slaved nodes).
    """

    def __init__(self, names, members, ref_points, masses, inertias, free, axes=None):
        # members: per body the node ids that follow it; axes: per body (n_members, 3) unit slide
        # axes, zero rows for fully slaved nodes (None: all fully slaved)
        self.names = list(names)
        self.n = len(self.names)
        nodes = np.concatenate(members) if members else np.zeros(0, np.int64)
        self.n_members = len(nodes)
        self.member_nodes = nodes
        counts = np.array([len(s) for s in members], dtype=np.int64)
        body = np.repeat(np.arange(self.n), counts)
        ax = np.concatenate(axes) if axes else np.zeros((self.n_members, 3))
        slid = np.flatnonzero(np.any(ax != 0.0, axis=1))  # member indices of the slid nodes
        # the slid nodes (host): member indices, node ids, their body, their unit axis (reference frame)
        self.slid_members, self.slid_nodes, self.slid_body, self.slid_axis = slid, nodes[slid], body[slid], ax[slid]
        if not self.n:
            return
        ends = np.cumsum(counts)
        self.rb_X = vec3_array(np.asarray(ref_points, float))
        self.rb_m = real_array(np.asarray(masses, float))
        self.rb_I0 = mat3_array(np.asarray(inertias, float))
        self.rb_free = vec6_array(np.asarray(free, float))
        self.rb_start = int_array(ends - counts)
        self.rb_end = int_array(ends)
        self.rbn_node = int_array(nodes)
        self.rbn_body = int_array(body)
        self.rbn_r0 = vec3_array(np.zeros((self.n_members, 3)))
        self.rbn_axis = vec3_array(ax)
        self._serial = serial_loop(self.n_members, NS_PER_BODY_NODE)  # _place_members on one thread
        self._ref_points = np.asarray(ref_points, float)
        self._body_of_member = body

    def new_state(self) -> "BodyState":
        """The bodies' motion for a new solve: at rest in the reference pose."""
        return BodyState(self)

    def set_r0(self, node_X: np.ndarray) -> None:
        if self.n:
            self.rbn_r0.from_numpy(node_X[self.member_nodes] - self._ref_points[self._body_of_member])

    def step(self, s: "BodyState", node_X, node_u, node_v, node_r, node_minv, dt: float, load_factor: float,
             load_factor_next: float, sums) -> None:
        """Integrate every body one step from the nodal residuals, then move the body nodes (slid
        nodes along their axes with node_minv, which holds their own inverse mass)."""
        if self.n:
            _bodies_step(dt, load_factor, load_factor_next, sums, node_X, node_u, node_v, node_r, node_minv,
                         self.rb_X, s.rb_u, s.rb_R, s.rb_v, s.rb_w, self.rb_m, self.rb_I0, self.rb_free,
                         self.rb_start, self.rb_end, s.rb_res, s.load_start, s.load_end, s.u_start, s.u_end,
                         self.rbn_node, self.rbn_r0, self.rbn_axis, s.slide_s, s.slide_sv)
            _place_members(node_X, node_u, node_v, self.rb_X, s.rb_u, s.rb_R, s.rb_v, s.rb_w, self.rbn_node,
                           self.rbn_body, self.rbn_r0, self.rbn_axis, s.slide_s, s.slide_sv, 0, self._serial)

    def place_members(self, s: "BodyState", node_X, node_u, node_v) -> None:
        """Put the body nodes where the bodies are (after the state was set from outside: slid
        nodes keep their offset and rate along the axis, read from their displacement and velocity)."""
        if self.n:
            _place_members(node_X, node_u, node_v, self.rb_X, s.rb_u, s.rb_R, s.rb_v, s.rb_w, self.rbn_node,
                           self.rbn_body, self.rbn_r0, self.rbn_axis, s.slide_s, s.slide_sv, 1, self._serial)


class BodyState:
    """The motion and loads of a model's rigid bodies: what a solve changes.

    Arrays (B bodies): rb_u (mm) reference-point displacement, rb_R rotation, rb_v (mm/s), rb_w
    (rad/s), rb_res (B, 6) force (N) and moment (N mm) sum of the last increment, load_start /
    load_end (B, 6) applied force and moment at the step's start and end, u_start / u_end (B, 6)
    prescribed DOF values; per body node: slide_s (mm) and slide_sv (mm/s), a slid node's offset
    along its axis and its rate (scratch between ``_bodies_step`` and ``_place_members``).
    """

    MOTION = ("rb_u", "rb_v", "rb_w", "rb_R")  # what a snapshot keeps (the rest is rebuilt by a step)

    def __init__(self, bodies: BodyData):
        self.n = bodies.n
        if not self.n:
            return
        zeros3 = np.zeros((self.n, 3))
        self.rb_u, self.rb_v, self.rb_w = vec3_array(zeros3), vec3_array(zeros3), vec3_array(zeros3)
        self.rb_R = mat3_array(np.tile(np.eye(3), (self.n, 1, 1)))  # at rest in the reference pose
        self.rb_res, self.load_start, self.load_end, self.u_start, self.u_end = (
            vec6_array(np.zeros((self.n, 6))) for _ in range(5))
        self.slide_s = real_array(np.zeros(bodies.n_members))
        self.slide_sv = real_array(np.zeros(bodies.n_members))

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Reference-node motion and load balance: u (B,3) mm, rotation (B,3) rad, R, residual (B,6)."""
        if not self.n:
            return {"u": np.zeros((0, 3)), "rotation": np.zeros((0, 3)), "R": np.zeros((0, 3, 3)),
                    "residual": np.zeros((0, 6))}
        R = self.rb_R.to_numpy()
        if R.dtype != np.float64:  # single precision: orthonormal to 1e-7 only; the nearest rotation, in float64
            U, _, Vt = np.linalg.svd(R.astype(np.float64))
            R = U @ Vt
        return {"u": self.rb_u.to_numpy(), "rotation": rotation_vector_np(R), "R": R,
                "residual": self.rb_res.to_numpy()}


@kernel
def _bodies_step(dt: float, load_factor: float, load_factor_next: float, sums: REAL, node_X: VEC3, node_u: VEC3,
                 node_v: VEC3, node_r: VEC3, node_minv: REAL, rb_X: VEC3, rb_u: VEC3, rb_R: MAT3, rb_v: VEC3,
                 rb_w: VEC3, rb_m: REAL, rb_I0: MAT3, rb_free: VEC6, rb_start: INT, rb_end: INT, rb_res: VEC6,
                 load_start: VEC6, load_end: VEC6, u_start: VEC6, u_end: VEC6, rbn_node: INT, rbn_r0: VEC3,
                 rbn_axis: VEC3, slide_s: REAL, slide_sv: REAL):
    c = sums[Sum.C]
    reset = sums[Sum.RESET]
    h = 0.5 * c * dt
    kick = (1.0 - 0.5 * reset) * dt  # a half step from rest after a kinetic-damping reset
    ti.loop_config(serialize=True)  # a fixed summation order: results identical run to run
    for b in range(rb_m.shape[0]):
        load = load_start[b] + load_factor * (load_end[b] - load_start[b])
        R = rb_R[b]
        F = ti.Vector([load[0], load[1], load[2]])
        M = ti.Vector([load[3], load[4], load[5]])
        for j in range(rb_start[b], rb_end[b]):
            r = R @ rbn_r0[j]
            i = rbn_node[j]
            f = node_r[i]
            if rbn_axis[j].dot(rbn_axis[j]) > 0.0:  # a slid node: its own DOF along n, the body takes the rest
                n = R @ rbn_axis[j]
                s = (node_X[i] + node_u[i] - rb_X[b] - rb_u[b] - r).dot(n)
                r += s * n
                fn = f.dot(n)
                f -= fn * n
                sv = (node_v[i] - rb_v[b] - rb_w[b].cross(r)).dot(n) * (1.0 - reset)
                sv = ((1.0 - h) * sv + kick * node_minv[i] * fn) / (1.0 + h)
                slide_sv[j] = sv
                slide_s[j] = s + dt * sv
            F += f
            M += r.cross(f)
        rb_res[b] = ti.Vector([F[0], F[1], F[2], M[0], M[1], M[2]])
        v = rb_v[b]
        w = rb_w[b]
        if reset == 1.0:
            v = ti.Vector([0.0, 0.0, 0.0])
            w = ti.Vector([0.0, 0.0, 0.0])
        Is = R @ rb_I0[b] @ R.transpose()
        v = ((1.0 - h) * v + kick * F / rb_m[b]) / (1.0 + h)
        # angular acceleration from the free rows of Is alpha = M, with alpha = 0 on the held
        # rotations: Is^-1 M would let the reaction moment of a held rotation drive the free ones
        # through the products of inertia, and the free moments could then never balance (the
        # passive-flexion knee stalled at a 0.5 % moment residual about the held flexion axis)
        A = Is
        rhs = M
        eye = ti.Matrix.identity(float, 3)
        for k in ti.static(range(3)):
            if rb_free[b][k + 3] == 0.0:
                for j in ti.static(range(3)):
                    A[k, j] = eye[k, j]
                rhs[k] = 0.0
        w = ((1.0 - h) * w + kick * (A.inverse() @ rhs)) / (1.0 + h)
        target = u_start[b] + load_factor_next * (u_end[b] - u_start[b])
        theta = vector_from_rotation(R)
        for k in ti.static(range(3)):
            if rb_free[b][k] == 0.0:
                v[k] = (target[k] - rb_u[b][k]) / dt
            if rb_free[b][k + 3] == 0.0:
                w[k] = (target[k + 3] - theta[k]) / dt
        rb_v[b] = v
        rb_w[b] = w
        rb_u[b] += dt * v
        rb_R[b] = orthonormalise(rotation_from_vector(dt * w) @ R)


@kernel
def _place_members(node_X: VEC3, node_u: VEC3, node_v: VEC3, rb_X: VEC3, rb_u: VEC3, rb_R: MAT3, rb_v: VEC3,
                   rb_w: VEC3, rbn_node: INT, rbn_body: INT, rbn_r0: VEC3, rbn_axis: VEC3, slide_s: REAL,
                   slide_sv: REAL,
                   recover: ti.i32, serial: ti.template()):
    # recover = 1 (a state set from outside): the slid nodes keep their displacement and velocity,
    # their offsets and rates are read from them (placing them again would round them anew, and a
    # resumed run would then differ from the uninterrupted one in the last bits)
    ti.loop_config(serialize=serial)
    for j in range(rbn_node.shape[0]):
        b = rbn_body[j]
        i = rbn_node[j]
        r = rb_R[b] @ rbn_r0[j]
        if rbn_axis[j].dot(rbn_axis[j]) > 0.0:  # a slid node: its offset along the turned axis
            n = rb_R[b] @ rbn_axis[j]
            if recover == 1:
                slide_s[j] = (node_X[i] + node_u[i] - rb_X[b] - rb_u[b] - r).dot(n)
                slide_sv[j] = (node_v[i] - rb_v[b] - rb_w[b].cross(r + slide_s[j] * n)).dot(n)
            else:
                r += slide_s[j] * n
                node_v[i] = rb_v[b] + rb_w[b].cross(r) + slide_sv[j] * n
                node_u[i] = rb_X[b] + rb_u[b] + r - node_X[i]
        else:
            node_v[i] = rb_v[b] + rb_w[b].cross(r)
            node_u[i] = rb_X[b] + rb_u[b] + r - node_X[i]


def vec6_array(values: np.ndarray):
    a = ti.Vector.ndarray(6, float, values.shape[0])
    a.from_numpy(values)
    return a
