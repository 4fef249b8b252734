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

from .kernels import G_C, G_RESET
from .launch import serial_loop
from .types import INT, MAT3, REAL, VEC3, VEC6, int_array, mat3_array, real_array, vec3_array

NS_PER_SLAVE_NODE = 10  # one thread's _place_slaves time per slaved node, float64, estimated (tiknee.solver.launch)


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


def rotation_vector_np(R: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`vector_from_rotation` for R (..., 3, 3)."""
    c = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    th = np.arccos(c)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.where(th > 1e-8, th / np.where(th > 1e-8, np.sin(th), 1.0), 1.0)
    return v * s[..., None]


class BodyData:
    """Device data of all rigid bodies and couplings of a model.

    Arrays: rb_X (B, mm) reference point, rb_u (mm), rb_R, rb_v (mm/s), rb_w (rad/s), rb_m (tonne),
    rb_I0 (tonne mm^2, about the reference point, reference configuration), rb_free (B, 6) 1 free
    / 0 fixed, rb_start / rb_end slave ranges, rb_res (B, 6) force (N) and moment (N mm) sum,
    load_a / load_b (B, 6) applied force and moment at step start / end, up_a / up_b (B, 6)
    prescribed DOF values; sl_node, sl_body, sl_r0 per slaved node.
    """

    def __init__(self, names, slaves, ref_points, masses, inertias, free, axes=None):
        # axes: per body (n_slaves, 3) unit slide axes, zero rows for fully slaved nodes (None: all
        # fully slaved)
        self.names = list(names)
        self.n = len(self.names)
        sl = np.concatenate(slaves) if slaves else np.zeros(0, np.int64)
        self.n_slaves = len(sl)
        self.slave_nodes = sl
        counts = np.array([len(s) for s in slaves], dtype=np.int64)
        body = np.repeat(np.arange(self.n), counts)
        ax = np.concatenate(axes) if axes else np.zeros((self.n_slaves, 3))
        slid = np.flatnonzero(np.any(ax != 0.0, axis=1))  # slave indices of the slid nodes
        # the slid nodes (host): node ids, their body, their unit axis (reference frame)
        self.slid_slaves, self.slid_nodes, self.slid_body, self.slid_axis = slid, sl[slid], body[slid], ax[slid]
        if not self.n:
            return
        ends = np.cumsum(counts)
        zeros3 = np.zeros((self.n, 3))
        self.rb_X = vec3_array(np.asarray(ref_points, float))
        self.rb_u, self.rb_v, self.rb_w = vec3_array(zeros3), vec3_array(zeros3), vec3_array(zeros3)
        self.rb_R = mat3_array(np.tile(np.eye(3), (self.n, 1, 1)))
        self.rb_m = real_array(np.asarray(masses, float))
        self.rb_I0 = mat3_array(np.asarray(inertias, float))
        self.rb_free = _vec6_array(np.asarray(free, float))
        self.rb_start = int_array(ends - counts)
        self.rb_end = int_array(ends)
        self.rb_res, self.load_a, self.load_b, self.up_a, self.up_b = (
            _vec6_array(np.zeros((self.n, 6))) for _ in range(5))
        self.sl_node = int_array(sl)
        self.sl_body = int_array(body)
        self.sl_r0 = vec3_array(np.zeros((self.n_slaves, 3)))
        self.sl_axis = vec3_array(ax)
        self.sl_s = real_array(np.zeros(self.n_slaves))  # slid nodes' offset (mm) and its rate (mm/s),
        self.sl_sv = real_array(np.zeros(self.n_slaves))  # scratch between _bodies_step and _place_slaves
        self._serial = serial_loop(self.n_slaves, NS_PER_SLAVE_NODE)  # _place_slaves on one thread
        self._ref_points = np.asarray(ref_points, float)
        self._body_of_slave = body

    def reset(self) -> None:
        """Every body at rest in the reference pose."""
        if self.n:
            for arr in (self.rb_u, self.rb_v, self.rb_w):
                arr.fill(0.0)
            R = self.rb_R.to_numpy()
            R[:] = np.eye(3)
            self.rb_R.from_numpy(R)

    def set_r0(self, node_X: np.ndarray) -> None:
        if self.n:
            self.sl_r0.from_numpy(node_X[self.slave_nodes] - self._ref_points[self._body_of_slave])

    def step(self, node_X, node_u, node_v, node_r, node_minv, dt: float, lam_now: float, lam_next: float,
             glob) -> None:
        """Integrate every body one step from the nodal residuals, then move the slaved nodes (slid
        nodes along their axes with node_minv, which holds their own inverse mass)."""
        if self.n:
            _bodies_step(dt, lam_now, lam_next, glob, node_X, node_u, node_v, node_r, node_minv, self.rb_X, self.rb_u,
                         self.rb_R, self.rb_v, self.rb_w, self.rb_m, self.rb_I0, self.rb_free, self.rb_start,
                         self.rb_end, self.rb_res, self.load_a, self.load_b, self.up_a, self.up_b, self.sl_node,
                         self.sl_r0, self.sl_axis, self.sl_s, self.sl_sv)
            _place_slaves(node_X, node_u, node_v, self.rb_X, self.rb_u, self.rb_R, self.rb_v,
                          self.rb_w, self.sl_node, self.sl_body, self.sl_r0, self.sl_axis, self.sl_s, self.sl_sv,
                          0, self._serial)

    def place_slaves(self, node_X, node_u, node_v) -> None:
        """Put the slaved nodes where the bodies are (after the state was set from outside: slid
        nodes keep their offset and rate along the axis, read from their displacement and velocity)."""
        if self.n:
            _place_slaves(node_X, node_u, node_v, self.rb_X, self.rb_u, self.rb_R, self.rb_v,
                          self.rb_w, self.sl_node, self.sl_body, self.sl_r0, self.sl_axis, self.sl_s, self.sl_sv,
                          1, self._serial)

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Reference-node motion and load balance: u (B,3) mm, rotation (B,3) rad, R, residual (B,6)."""
        if not self.n:
            return {"u": np.zeros((0, 3)), "rotation": np.zeros((0, 3)), "R": np.zeros((0, 3, 3)),
                    "residual": np.zeros((0, 6))}
        R = self.rb_R.to_numpy()[: self.n]
        return {"u": self.rb_u.to_numpy()[: self.n], "rotation": rotation_vector_np(R), "R": R,
                "residual": self.rb_res.to_numpy()[: self.n]}


@ti.kernel
def _bodies_step(dt: float, lam_now: float, lam_next: float, glob: REAL, node_X: VEC3, node_u: VEC3, node_v: VEC3,
                 node_r: VEC3, node_minv: REAL, rb_X: VEC3, rb_u: VEC3, rb_R: MAT3, rb_v: VEC3, rb_w: VEC3,
                 rb_m: REAL, rb_I0: MAT3, rb_free: VEC6, rb_start: INT, rb_end: INT, rb_res: VEC6, load_a: VEC6,
                 load_b: VEC6, up_a: VEC6, up_b: VEC6, sl_node: INT, sl_r0: VEC3, sl_axis: VEC3, sl_s: REAL,
                 sl_sv: REAL):
    c = glob[G_C]
    reset = glob[G_RESET]
    h = 0.5 * c * dt
    kick = (1.0 - 0.5 * reset) * dt  # a half step from rest after a kinetic-damping reset
    ti.loop_config(serialize=True)  # a fixed summation order: results identical run to run
    for b in range(rb_m.shape[0]):
        load = load_a[b] + lam_now * (load_b[b] - load_a[b])
        R = rb_R[b]
        F = ti.Vector([load[0], load[1], load[2]])
        M = ti.Vector([load[3], load[4], load[5]])
        for j in range(rb_start[b], rb_end[b]):
            r = R @ sl_r0[j]
            i = sl_node[j]
            f = node_r[i]
            if sl_axis[j].dot(sl_axis[j]) > 0.0:  # a slid node: its own DOF along n, the body takes the rest
                n = R @ sl_axis[j]
                s = (node_X[i] + node_u[i] - rb_X[b] - rb_u[b] - r).dot(n)
                r += s * n
                fn = f.dot(n)
                f -= fn * n
                sv = (node_v[i] - rb_v[b] - rb_w[b].cross(r)).dot(n) * (1.0 - reset)
                sv = ((1.0 - h) * sv + kick * node_minv[i] * fn) / (1.0 + h)
                sl_sv[j] = sv
                sl_s[j] = s + dt * sv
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
        target = up_a[b] + lam_next * (up_b[b] - up_a[b])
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


@ti.kernel
def _place_slaves(node_X: VEC3, node_u: VEC3, node_v: VEC3, rb_X: VEC3, rb_u: VEC3, rb_R: MAT3, rb_v: VEC3,
                  rb_w: VEC3, sl_node: INT, sl_body: INT, sl_r0: VEC3, sl_axis: VEC3, sl_s: REAL, sl_sv: REAL,
                  recover: ti.i32, serial: ti.template()):
    # recover = 1 (a state set from outside): the slid nodes keep their displacement and velocity,
    # their offsets and rates are read from them (placing them again would round them anew, and a
    # resumed run would then differ from the uninterrupted one in the last bits)
    ti.loop_config(serialize=serial)
    for j in range(sl_node.shape[0]):
        b = sl_body[j]
        i = sl_node[j]
        r = rb_R[b] @ sl_r0[j]
        if sl_axis[j].dot(sl_axis[j]) > 0.0:  # a slid node: its offset along the turned axis
            n = rb_R[b] @ sl_axis[j]
            if recover == 1:
                sl_s[j] = (node_X[i] + node_u[i] - rb_X[b] - rb_u[b] - r).dot(n)
                sl_sv[j] = (node_v[i] - rb_v[b] - rb_w[b].cross(r + sl_s[j] * n)).dot(n)
            else:
                r += sl_s[j] * n
                node_v[i] = rb_v[b] + rb_w[b].cross(r) + sl_sv[j] * n
                node_u[i] = rb_X[b] + rb_u[b] + r - node_X[i]
        else:
            node_v[i] = rb_v[b] + rb_w[b].cross(r)
            node_u[i] = rb_X[b] + rb_u[b] + r - node_X[i]


def _vec6_array(values: np.ndarray):
    a = ti.Vector.ndarray(6, float, values.shape[0])
    a.from_numpy(values)
    return a
