"""Couplings, rigid bodies, springs and prescribed motion: balance and rigidity checks."""

import numpy as np
import pytest

from helpers import box
from tiknee.materials import StVenantKirchhoff
from tiknee.solver import FixedDofs, LoadStep, Model, RigidBody, Solver, Springs

MAT = StVenantKirchhoff(100.0, 0.3, 1e-9)


@pytest.mark.slow
def test_moment_through_coupling_is_balanced_by_reactions():
    mesh = box("hexahedron", (2, 2, 4), (4.0, 4.0, 8.0))
    ref = np.array([2.0, 2.0, 9.0])  # reference node above the top face
    body = RigidBody("top", nodes="zmax", ref_point=tuple(ref))
    model = Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("zmin")], bodies=[body])
    F = np.array([0.5, -0.3, -2.0])
    M = np.array([3.0, -2.0, 1.5])  # N mm
    ctrl = model.control().set_body_load("top", force=F, moment=M)
    res = Solver(model).solve_step(LoadStep("load", ctrl, ramp_steps=200, tol_force=1e-9, tol_disp=1e-9))
    x = mesh.nodes + res.u
    reac = res.reactions
    ref_now = ref + res.body["u"][0]
    f_sum = reac.sum(0) + F
    m_sum = np.cross(x - ref_now, reac).sum(0) + M
    assert np.abs(f_sum).max() <= 1e-6 * np.abs(F).max()
    assert np.abs(m_sum).max() <= 1e-6 * np.abs(M).max()
    # the reference node reports the coupled nodes' motion: each slave sits where the reported
    # rotation and displacement of the reference node put it (to rounding)
    from scipy.spatial.transform import Rotation

    slaves = mesh.node_sets["zmax"]
    R = Rotation.from_rotvec(res.body["rotation"][0]).as_matrix()
    placed = ref_now + (mesh.nodes[slaves] - ref) @ R.T
    assert np.abs(res.body["rotation"][0]).max() > 1e-4
    assert np.allclose(x[slaves], placed, atol=1e-9 * np.abs(x).max())


def test_held_rotation_leaves_the_free_moments_balanced():
    """A coupling whose rotation about x is held, with its reference node off the block's axis
    (so its inertia about the reference has products of inertia): the free moments (y, z) balance
    to the tolerance and the held one is a reaction."""
    mesh = box("hexahedron", (2, 2, 4), (4.0, 4.0, 8.0))
    ref = np.array([7.0, 2.0, 11.0])
    model = Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("zmin")],
                            bodies=[RigidBody("top", nodes="zmax", ref_point=tuple(ref), fixed_dofs=(3,))])
    M = np.array([30.0, -2.0, 1.5])  # N mm; the 30 about x is held by the reference node
    ctrl = model.control().set_body_load("top", moment=M)
    res = Solver(model).solve_step(LoadStep("load", ctrl, ramp_steps=200, tol_force=1e-9, tol_disp=1e-9,
                                            max_steps=20_000))
    x = mesh.nodes + res.u
    m_sum = np.cross(x - (ref + res.body["u"][0]), res.reactions).sum(0) + M
    assert np.abs(m_sum[1:]).max() <= 1e-6 * np.abs(M).max()
    assert abs(res.body["residual"][0, 3]) > 1.0  # the held rotation carries a reaction moment
    assert abs(res.body["rotation"][0, 0]) < 1e-12


def test_rigid_part_moves_as_one_and_carries_the_load():
    from tiknee.mesh import Mesh, ElementBlock
    base = box("hexahedron", (2, 2, 2), (2.0, 2.0, 2.0))
    top = box("hexahedron", (2, 2, 2), (2.0, 2.0, 2.0))
    # stack 'top' on 'base', sharing the interface nodes (a merged-node tie)
    nodes = np.vstack([base.nodes, top.nodes + [0, 0, 2.0]])
    conn_top = top.blocks["block"].conn + base.n_nodes
    shared = {}
    for i in top.node_sets["zmin"]:
        j = base.node_sets["zmax"][np.argmin(np.linalg.norm(base.nodes[base.node_sets["zmax"]] - top.nodes[i], axis=1))]
        shared[i + base.n_nodes] = j
    conn_top = np.vectorize(lambda k: shared.get(k, k))(conn_top)
    used = np.unique(np.concatenate([base.blocks["block"].conn.ravel(), conn_top.ravel()]))
    remap = -np.ones(len(nodes), int)
    remap[used] = np.arange(len(used))
    mesh = Mesh(nodes[used], {"base": ElementBlock("base", "hexahedron", remap[base.blocks["block"].conn]),
                              "bone": ElementBlock("bone", "hexahedron", remap[conn_top])},
                {"bottom": remap[base.node_sets["zmin"]]})
    model = Model.from_mesh(mesh, {"base": MAT, "bone": StVenantKirchhoff(1000.0, 0.3, 2e-9)},
                            fixed=[FixedDofs("bottom")], bodies=[RigidBody("bone", part="bone")])
    ctrl = model.control().set_body_load("bone", force=(0.2, 0.1, -1.0), moment=(0.3, 0.0, 0.2))
    res = Solver(model).solve_step(LoadStep("load", ctrl, ramp_steps=200, tol_force=1e-9, tol_disp=1e-9))
    ids = mesh.part_nodes("bone")
    X, x = mesh.nodes[ids], mesh.nodes[ids] + res.u[ids]
    d0 = np.linalg.norm(X[:, None] - X[None], axis=2)
    d1 = np.linalg.norm(x[:, None] - x[None], axis=2)
    assert np.abs(d1 - d0).max() <= 1e-12 * d0.max()
    assert np.abs(res.u[ids]).max() > 1e-4  # it did move
    assert np.allclose(res.reactions.sum(0), [-0.2, -0.1, 1.0], rtol=1e-6)


def test_springs_to_ground_and_tension_only():
    mesh = box("hexahedron", (1, 1, 1), (1.0, 1.0, 1.0))
    top = mesh.node_sets["zmax"]
    k = 5.0
    grounded = Springs("ground", nodes_a=top, stiffness=k, rest_length=0.0)
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(1e3, 0.3, 1e-9)}, fixed=[FixedDofs("zmin")],
                            springs=[grounded])
    F = np.array([0.0, 0.0, 0.4])
    ctrl = model.control().add_total_force("zmax", F)
    res = Solver(model).solve_step(LoadStep("pull", ctrl, ramp_steps=100, tol_force=1e-10, tol_disp=1e-10))
    # springs and the block share the load; the spring forces are k * displacement exactly
    assert np.allclose(res.spring_force, k * np.linalg.norm(res.u[top], axis=1), rtol=1e-9)
    assert np.allclose(res.reactions.sum(0) - k * res.u[top].sum(0), -F, rtol=1e-6, atol=1e-9)
    # tension-only node-to-node springs across the block carry nothing in compression
    bottom = mesh.node_sets["zmin"]
    order_t = top[np.lexsort(mesh.nodes[top, :2].T)]
    order_b = bottom[np.lexsort(mesh.nodes[bottom, :2].T)]
    ties = Springs("ties", nodes_a=order_b, nodes_b=order_t, stiffness=50.0, tension_only=True)
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(1e3, 0.3, 1e-9)}, fixed=[FixedDofs("zmin")],
                            springs=[ties])
    push = Solver(model).solve_step(LoadStep("push", model.control().add_total_force("zmax", -F), ramp_steps=100,
                                             tol_force=1e-10, tol_disp=1e-10))
    assert np.all(push.spring_force == 0.0)
    pull = Solver(model).solve_step(LoadStep("pull", model.control().add_total_force("zmax", F), ramp_steps=100,
                                             tol_force=1e-10, tol_disp=1e-10))
    assert np.all(pull.spring_force > 0.0)


def test_prescribed_displacement_is_reached_and_reported_as_reaction():
    mesh = box("tetra", (2, 2, 2), (2.0, 2.0, 2.0))
    model = Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("zmin"), FixedDofs("zmax", (2,))])
    ctrl = model.control().prescribe("zmax", 2, -0.01)
    res = Solver(model).solve_step(LoadStep("press", ctrl, ramp_steps=100, tol_force=1e-9, tol_disp=1e-9))
    assert np.allclose(res.u[mesh.node_sets["zmax"], 2], -0.01, rtol=1e-12)
    top, bot = res.reactions[mesh.node_sets["zmax"], 2].sum(), res.reactions[mesh.node_sets["zmin"], 2].sum()
    assert top < 0 and top == pytest.approx(-bot, rel=1e-6)


def test_constraint_errors_name_the_culprit():
    mesh = box("hexahedron", (1, 1, 1), (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="also have fixed DOFs"):
        Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("zmax")], bodies=[RigidBody("b", nodes="zmax")])
    with pytest.raises(KeyError, match="node set 'nope'"):
        Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("nope")])
    with pytest.raises(KeyError, match=r"parts \['block'\] have no material"):
        Model.from_mesh(mesh, {})
    with pytest.raises(ValueError, match="give part= .* or nodes="):
        RigidBody("b")


def _slid_bar(angle_deg: float = 0.0):
    """A bar (8 x 2 x 2 mm, H8) along a = Q e_x, Q a rotation by 40 degrees about (1, 2, 2): its end
    x = 0 fixed, its bottom face (z = 0 before rotation) slid on a rigid base along a, and a dead
    traction along a on its far end. With nu = 0 the exact St Venant-Kirchhoff answer is the
    uniform stretch F = I + (lambda - 1) a a^T, lambda from P = lambda E (lambda^2 - 1) / 2 (the
    bottom face's constraint is then inactive across a). The base turns by ``angle_deg`` about a
    (prescribed), which carries the whole bar round a: rotation about the traction's line leaves
    the load unchanged, and the exact answer is that rotation times the stretch."""
    from scipy.spatial.transform import Rotation

    Q = Rotation.from_rotvec(np.radians(40.0) * np.array([1.0, 2.0, 2.0]) / 3.0).as_matrix()
    base = box("hexahedron", (4, 2, 2), (8.0, 2.0, 2.0))
    mesh = base.copy(nodes=base.nodes @ Q.T)
    a = Q[:, 0]
    xmin = mesh.node_sets["xmin"]
    bottom = np.setdiff1d(mesh.node_sets["zmin"], xmin)
    mat = StVenantKirchhoff(100.0, 0.0, 1e-9)
    ref = tuple(mesh.nodes[xmin].mean(axis=0))
    body = RigidBody("base", nodes=xmin, slide_nodes=bottom, slide_axis=tuple(a), ref_point=ref,
                     fixed_dofs=(0, 1, 2, 3, 4, 5), ref_mass=1e-9, ref_inertia=1e-9)
    model = Model.from_mesh(mesh, {"block": mat}, bodies=[body])
    t = 2.0  # MPa, nominal: lambda about 1.02
    ctrl = model.control().add_traction(mesh.surfaces["xmax"], mesh.nodes, t * a)
    turn = np.radians(angle_deg) * a
    for k in range(3):
        ctrl.prescribe_body("base", 3 + k, turn[k])
    step = LoadStep("pull", ctrl, ramp_steps=400, tol_force=1e-9, tol_disp=1e-9, max_steps=60_000)
    res = Solver(model).solve_step(step)
    lam = np.roots([mat.E / 2.0, 0.0, -mat.E / 2.0, -t]).real.max()
    R = Rotation.from_rotvec(turn).as_matrix()
    X = mesh.nodes - np.asarray(ref)
    exact = (X + (lam - 1.0) * np.outer(X @ a, a)) @ R.T - X
    return mesh, model, res, a, bottom, lam, exact, t


@pytest.mark.parametrize("angle_deg", [0.0, 25.0])
def test_slid_nodes_move_along_their_axis_only(angle_deg):
    """Nodes slid on a rigid body (RigidBody.slide_nodes) against the closed form: the bar
    stretches along the oblique slide axis with its bottom nodes moving along it (1e-6 relative:
    the tolerance 1e-9 of the relaxation leaves far less); the base, which holds them across the
    axis, takes no force along it; and on a base turned 25 degrees the axis turns with it."""
    mesh, model, res, a, bottom, lam, exact, t = _slid_bar(angle_deg)
    assert lam - 1.0 > 0.01
    scale = np.abs(exact).max()
    assert np.abs(res.u - exact).max() <= 1e-6 * scale
    along = (res.u[bottom] @ a)
    assert along.max() > 0.5 * (lam - 1.0) * 8.0  # the slid nodes did move along the axis
    # nothing along the axis reaches the base: its reaction there is only what the fixed end takes
    fixed_end = mesh.node_sets["xmin"]
    area = 4.0
    reaction = -res.body["residual"][0, :3]
    assert abs(reaction @ a + t * area) <= 1e-6 * t * area
    # with the slid nodes pushed off the axis the in-plane force would reach the base: the
    # base's reaction across the axis is zero here, as the exact field has no stress there
    across = reaction - (reaction @ a) * a
    assert np.linalg.norm(across) <= 1e-6 * t * area
    assert fixed_end.size and bottom.size


def test_slide_nodes_errors_name_the_nodes():
    mesh = box("hexahedron", (1, 1, 1), (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="slide_axis"):
        RigidBody("b", nodes="zmin", slide_axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="slide_nodes .* also fully"):
        Model.from_mesh(mesh, {"block": MAT},
                        bodies=[RigidBody("b", nodes="zmin", slide_nodes=mesh.node_sets["zmin"][:1])])
