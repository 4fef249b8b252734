"""Frictionless contact: uniform punch pressure, force balance, no penetration, two-pass symmetry,
a master edge that only two passes keep out, sub-surface totals, and the closest-point projection against a
NumPy twin."""

import numpy as np
import pytest
import taichi as ti

from helpers import combine
from tiknee.materials import StVenantKirchhoff
from tiknee.mesh import box_hex, box_tet
from tiknee.solver import ContactPair, FixedDofs, LoadStep, Model, RigidBody, Solver, Tie
from tiknee.solver.contact import A_MAX, contact_step_radius, surface_pressure, worst_contact_step_radius
from tiknee.solver.errors import NotConvergedError
from tiknee.solver.contact_geometry import closest_on_triangle, closest_on_triangle_np, triangles_of
from tiknee.solver.types import int_array

MAT = StVenantKirchhoff(10.0, 0.3, 1e-9)
SYMMETRY = [FixedDofs("block_zmin", (2,)), FixedDofs("block_xmin", (0,)), FixedDofs("block_ymin", (1,))]


def test_closest_point_matches_numpy_twin():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(3, 3))
    pts = rng.normal(size=(500, 3)) * 2.0
    out = ti.Vector.ndarray(3, float, len(pts))
    inp = ti.Vector.ndarray(3, float, len(pts))
    inp.from_numpy(pts)

    @ti.kernel
    def run(inp: ti.types.ndarray(ndim=1), out: ti.types.ndarray(ndim=1), a: ti.types.vector(3, float),
            b: ti.types.vector(3, float), c: ti.types.vector(3, float)):
        for i in range(inp.shape[0]):
            out[i] = closest_on_triangle(inp[i], a, b, c)

    run(inp, out, *tri)
    w = out.to_numpy()
    ref = np.array([closest_on_triangle_np(p, *tri) for p in pts])
    assert np.allclose(w, ref, atol=1e-12)
    # the point found is the closest: no point of a fine sample of the triangle is nearer
    s = rng.dirichlet(np.ones(3), 4000)
    samples = s @ tri
    for p, wi in zip(pts[:50], w[:50]):
        d = np.linalg.norm(p - wi @ tri)
        assert d <= np.linalg.norm(samples - p, axis=1).min() + 1e-12


@pytest.mark.parametrize("generator,step", [(box_hex, 0.05), (box_tet, 0.05), (box_hex, 0.07)],
                         ids=["hex", "tet", "hex-large-step"])
def test_flat_punch_gives_uniform_pressure_and_balance(generator, step):
    """Also a stability check: a multiplier step near the largest stable one (0.075 with the
    default penalty and damping) runs at the model's time step."""
    mesh = combine(block=(generator((4, 4, 2), (4.0, 4.0, 2.0)), (0, 0, 0)),
                   plate=(box_hex((3, 3, 1), (6.0, 6.0, 1.0)), (-1, -1, 2.05)))
    model = Model.from_mesh(mesh, {"block": MAT, "plate": MAT}, fixed=SYMMETRY,
                            bodies=[RigidBody("plate", part="plate", fixed_dofs=(0, 1, 2, 3, 4, 5))],
                            contacts=[ContactPair("top", slave="block_zmax", master="plate_zmin",
                                                  multiplier_step=step)])
    ctrl = model.control().prescribe_body("plate", 2, -0.15)
    res = Solver(model).solve_step(LoadStep("press", ctrl, ramp_steps=300, tol_force=1e-8, tol_disp=1e-8))
    c = res.contact["top"]
    p = c["pressure"]
    assert np.all(c["status"])
    assert np.std(p) / np.mean(p) < 0.02
    # uniaxial stress in St Venant-Kirchhoff at a 5 % shortening: P = lambda E Green
    lam = 1.0 - 0.1 / 2.0
    assert np.mean(p) == pytest.approx(lam * MAT.E * (1 - lam ** 2) / 2, rel=0.005)
    assert c["total_normal_force"] == pytest.approx(res.body["residual"][0, 2], rel=0.005)
    assert c["total_normal_force"] == pytest.approx(res.reactions[:, 2].sum(), rel=0.005)  # support pushes up
    assert c["area"] == pytest.approx(16.0, rel=1e-12)
    # penetration bound: below 1e-3 of the element size at equilibrium (the multipliers close the gap)
    assert -c["gap"].min() < 1e-3 * 1.0


def test_plain_multiplier_update_is_unstable_and_the_default_law_is_not():
    """The linearised increment of one node in contact (contact_step_radius): the multiplier
    update alone (an integral control of the gap) grows perturbations on a node with little
    stiffness of its own; the default law with its penalty term damps them at every stiffness."""
    old = [contact_step_radius(a, 0.1, 0.0, 0.2) for a in (0.0, 0.1, 0.3)]
    assert min(old) > 1.05  # 1.19, 1.14, 1.07
    assert contact_step_radius(2.0, 0.1, 0.0, 0.2) < 1.0  # stiff nodes were fine
    rho, _ = worst_contact_step_radius(0.05, 0.25, 0.2)
    assert rho < 0.99
    # the check against a direct simulation of the same linear recurrence
    step, pen, zeta, a = 0.05, 0.25, 0.2, 0.01
    g, vdt, lam = 1e-3, 0.0, 0.0
    for _ in range(2000):
        lam = lam - step * g
        f = lam - pen * g - 2 * zeta * np.sqrt(step + pen) * vdt
        vdt = vdt + (-a * g + f)
        g = g + vdt
    assert abs(g) < 1e-3 * contact_step_radius(a, step, pen, zeta) ** 2000 * 50
    assert A_MAX == pytest.approx(3.24)


def _soft_block_under_a_plate(contact):
    """A soft block pressed by a rigid plate, in a model whose time step a stiff block sets, so
    that the block's contact nodes have (omega dt)^2 of about 1e-2: weakly held nodes."""
    stiff = StVenantKirchhoff(1000.0, 0.3, 1e-9)
    mesh = combine(block=(box_hex((3, 3, 2), (3.0, 3.0, 2.0)), (0, 0, 0)),
                   plate=(box_hex((2, 2, 1), (5.0, 5.0, 1.0)), (-1, -1, 2.05)),
                   stiff=(box_hex((1, 1, 1), (1.0, 1.0, 1.0)), (10, 0, 0)))
    model = Model.from_mesh(mesh, {"block": MAT, "plate": MAT, "stiff": stiff},
                            fixed=SYMMETRY + [FixedDofs("stiff_zmin", (0, 1, 2))],
                            bodies=[RigidBody("plate", part="plate", fixed_dofs=(0, 1, 2, 3, 4, 5))],
                            contacts=[contact])
    assert model.time_step.controlling.startswith("part 'stiff'")
    return model, LoadStep("press", model.control().prescribe_body("plate", 2, -0.15), ramp_steps=300,
                           tol_force=1e-8, tol_disp=1e-8, max_steps=5000)


@pytest.mark.slow
def test_weakly_held_contact_nodes_converge():
    """The knee's relaxation stalled on such nodes (a meniscus edge on the tibial cartilage) with
    the plain multiplier update; the default law converges and the plain one does not."""
    model, step = _soft_block_under_a_plate(ContactPair("top", slave="block_zmax", master="plate_zmin"))
    res = Solver(model).solve_step(step)
    p = res.contact["top"]["pressure"]
    lam = 1.0 - 0.1 / 2.0  # uniaxial St Venant-Kirchhoff at a 5 % shortening, as in the flat punch
    assert np.mean(p) == pytest.approx(lam * MAT.E * (1 - lam ** 2) / 2, rel=0.005)
    assert res.n_steps < 2000  # 700 measured
    plain = ContactPair("top", slave="block_zmax", master="plate_zmin")
    object.__setattr__(plain, "multiplier_step", 0.1)  # the former law, which validation now refuses
    object.__setattr__(plain, "penalty", 0.0)
    model, step = _soft_block_under_a_plate(plain)
    with pytest.raises(NotConvergedError):
        Solver(model).solve_step(step)


def _slide_one_node(master, block_origin, node_at, dxs, **pair) -> dict[str, np.ndarray]:
    """Gap, facet (-1: none) and normal force of one slave node, a corner of a small block above
    a rigid fixed ``master`` mesh, moved by each of ``dxs`` along x (one contact update from
    lambda = 0 each)."""
    mesh = combine(master=(master, (0, 0, 0)), block=(box_hex((1, 1, 1), (0.2, 0.2, 0.2)), block_origin))
    model = Model.from_mesh(mesh, {"master": MAT, "block": MAT},
                            bodies=[RigidBody("master", part="master", fixed_dofs=(0, 1, 2, 3, 4, 5))],
                            contacts=[ContactPair("c", slave="block_zmin", master="master_zmax", **pair)])
    solver = Solver(model)
    cp = model.contacts[0]
    block = mesh.part_nodes("block")
    node = block[np.argmin(np.linalg.norm(mesh.nodes[block] - node_at, axis=1))]
    s = int(np.flatnonzero(cp.slave_nodes == node)[0])
    out = {"gap": [], "facet": [], "fn": []}
    for dx in dxs:
        u = np.zeros((model.n_nodes, 3))
        u[block, 0] = dx
        solver.set_initial_state(u)
        cs = solver.state.contacts[0]
        cs.mult.fill(0.0)
        cp.update(cs, model.node_X, model.nodes_np, solver.state.node_u, solver.state.node_v, model.node_mass,
                  solver.dt, solver.state.slot_f, model.node_minv)
        for k, arr in (("gap", cs.gap), ("facet", cs.facet), ("fn", cs.fn)):
            out[k].append(arr.to_numpy()[s])
    return {k: np.array(v) for k, v in out.items()}


def _gaps_across_a_ridge(smooth: bool) -> np.ndarray:
    """Gap of one slave node moved across the ridge of a rigid roof (two faces at +-11.3 degrees),
    0.15 mm above it, in steps of 0.01 mm."""
    roof = box_hex((2, 1, 1), (2.0, 1.0, 1.0))
    roof.nodes[:, 2] -= 0.2 * np.abs(roof.nodes[:, 0] - 1.0)
    return _slide_one_node(roof, (0.7, 0.4, 1.15), [0.7, 0.4, 1.15], np.arange(0.0, 0.6001, 0.01),
                           smooth_normals=smooth)["gap"]


def test_smooth_normals_keep_the_gap_continuous_across_a_facet_edge():
    smooth, facet = _gaps_across_a_ridge(True), _gaps_across_a_ridge(False)
    assert np.all(smooth > 0) and np.all(facet > 0)
    # the surface slopes by 0.2, so a 0.01 mm move changes a continuous gap by about 2e-3 at most;
    # facet normals jump by d (1 - cos 22.6 deg) = 0.011 where the closest facet switches
    assert np.abs(np.diff(smooth)).max() < 4e-3
    assert np.abs(np.diff(facet)).max() > 8e-3


@pytest.mark.slow
def test_two_deformable_blocks_same_pressure_whichever_is_master():
    def run(slave, master):
        mesh = combine(block=(box_hex((4, 4, 2), (4.0, 4.0, 2.0)), (0, 0, 0)),
                       top=(box_hex((3, 3, 2), (4.0, 4.0, 2.0)), (0, 0, 2.01)))
        fixed = SYMMETRY + [FixedDofs("top_xmin", (0,)), FixedDofs("top_ymin", (1,)), FixedDofs("top_zmax", (2,))]
        model = Model.from_mesh(mesh, {"block": MAT, "top": MAT}, fixed=fixed,
                                contacts=[ContactPair("c", slave=slave, master=master, two_pass=True)])
        ctrl = model.control().prescribe("top_zmax", 2, -0.2)
        # 1e-6: with two passes the constraints are redundant on a flat interface and the split of
        # the load between the passes relaxes slowly (the total, and so the pressure, does not)
        res = Solver(model).solve_step(LoadStep("press", ctrl, ramp_steps=300, tol_force=1e-6, tol_disp=1e-6))
        x = mesh.nodes + res.u
        return [surface_pressure(res.contact, mesh.surfaces[s], x)[1] for s in ("block_zmax", "top_zmin")], res

    (pa_bot, pa_top), ra = run("block_zmax", "top_zmin")
    (pb_bot, pb_top), rb = run("top_zmin", "block_zmax")
    for p, q in ((pa_bot, pb_bot), (pa_top, pb_top)):
        assert np.abs(p - q).max() <= 0.02 * np.abs(p).max()
    # and each surface carries the same, uniform pressure (uniaxial compression of both blocks)
    assert np.std(pa_bot) / np.mean(pa_bot) < 0.02
    assert np.mean(pa_bot) == pytest.approx(np.mean(pa_top), rel=0.02)


def test_sub_surface_totals_add_up():
    mesh = combine(block=(box_hex((4, 4, 2), (4.0, 4.0, 2.0)), (0, 0, 0)),
                   plate=(box_hex((3, 3, 1), (6.0, 6.0, 1.0)), (-1, -1, 2.05)))
    top = mesh.surfaces["block_zmax"]
    centre_x = mesh.nodes[top.facets].mean(axis=1)[:, 0]
    mesh.add_surface(top.subset(centre_x < 2.0, "medial"))
    mesh.add_surface(top.subset(centre_x >= 2.0, "lateral"))
    model = Model.from_mesh(mesh, {"block": MAT, "plate": MAT}, fixed=SYMMETRY,
                            bodies=[RigidBody("plate", part="plate", fixed_dofs=(0, 1, 2, 3, 4, 5))],
                            contacts=[ContactPair("top", slave="block_zmax", master="plate_zmin",
                                                  sub_surfaces=("medial", "lateral"))])
    res = Solver(model).solve_step(LoadStep("press", model.control().prescribe_body("plate", 2, -0.1),
                                            ramp_steps=300, tol_force=1e-8, tol_disp=1e-8))
    c = res.contact["top"]
    # the nodes on the dividing line belong to both halves: their force is counted twice
    shared = np.isin(c["slave_nodes"], np.intersect1d(mesh.surfaces["medial"].nodes, mesh.surfaces["lateral"].nodes))
    total = c["total_normal_force:medial"] + c["total_normal_force:lateral"] - c["normal_force"][shared].sum()
    assert total == pytest.approx(c["total_normal_force"], rel=1e-12)
    assert c["peak_pressure:medial"] > 0 and c["peak_pressure:lateral"] > 0


def test_contact_input_errors():
    mesh = combine(block=(box_hex((1, 1, 1), (1.0, 1.0, 1.0)), (0, 0, 0)),
                   plate=(box_hex((1, 1, 1), (1.0, 1.0, 1.0)), (0, 0, 1.1)))
    with pytest.raises(KeyError, match="surface 'nope' is not in the mesh"):
        Model.from_mesh(mesh, {"block": MAT, "plate": MAT},
                        contacts=[ContactPair("c", slave="nope", master="plate_zmin")])
    with pytest.raises(ValueError, match="multiplier_step"):
        ContactPair("c", slave="a", master="b", multiplier_step=1.0)
    with pytest.raises(ValueError, match="penalty"):
        ContactPair("c", slave="a", master="b", penalty=-0.1)
    with pytest.raises(ValueError, match="unstable"):
        ContactPair("c", slave="a", master="b", multiplier_step=0.1, penalty=0.0)


def _punch_edge_penetration(two_pass) -> float:
    """Deepest point of a stiff punch's lower edge below a coarse soft surface (mm, > 0 inside).

    Quarter model: a soft block (2 mm elements) pressed 0.2 mm by a stiff 3 x 3 mm punch of
    1 mm elements whose edges x = 3 and y = 3 fall between the block's surface nodes (2 and 4).
    The block's top is the slave. The punch's edge nodes are then no slave's concern in one pass.
    """
    mesh = combine(block=(box_hex((4, 4, 2), (8.0, 8.0, 4.0)), (0, 0, 0)),
                   top=(box_hex((3, 3, 1), (3.0, 3.0, 1.0)), (0, 0, 4.0)))
    fixed = SYMMETRY + [FixedDofs("top_xmin", (0,)), FixedDofs("top_ymin", (1,)), FixedDofs("top_zmax", (2,))]
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(1.0, 0.3, 1e-9),
                                   "top": StVenantKirchhoff(100.0, 0.3, 1e-9)},
                            fixed=fixed, contacts=[ContactPair("c", slave="block_zmax", master="top_zmin",
                                                               two_pass=two_pass)])
    ctrl = model.control().prescribe("top_zmax", 2, -0.2)
    res = Solver(model).solve_step(LoadStep("press", ctrl, ramp_steps=300, tol_force=1e-4, tol_disp=1e-4))
    x = mesh.nodes + res.u
    # the slave surface as the contact sees it: its triangles, and the height of the one under
    # each punch node (barycentric coordinates in the x-y plane)
    tri = x[triangles_of(mesh.surfaces["block_zmax"])]
    deepest = -np.inf
    for p in x[mesh.surfaces["top_zmin"].nodes]:
        a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        l1 = ((p[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[1] - a[:, 1])) / det
        l2 = ((b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (p[0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
        inside = np.flatnonzero((l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9))
        t = inside[0]
        z = (1 - l1[t] - l2[t]) * tri[t, 0, 2] + l1[t] * tri[t, 1, 2] + l2[t] * tri[t, 2, 2]
        deepest = max(deepest, z - p[2])
    return float(deepest)


@pytest.mark.slow
def test_a_master_edge_sinks_into_a_coarse_slave_in_one_pass_but_not_in_two():
    one, two, edge = (_punch_edge_penetration(t) for t in (False, True, "boundary"))
    # measured: 0.098 mm of the 0.2 mm press in one pass, 2.5e-7 mm in two; the bounds leave
    # room for the solver tolerance (1e-4) without letting either case pass as the other.
    # The boundary nodes alone as reverse slaves suffice: the punch's face is flat
    assert one > 0.05
    assert two < 0.01 * one and edge < 0.01 * one


def _facets_beyond_the_edge(extension) -> tuple[np.ndarray, np.ndarray]:
    """Facet found (-1: none) and normal force for a slave node 0.05 mm inside a rigid plate's top
    plane and moved out past its edge x = 2 in steps of 0.02 mm (1 mm quads), from x = 1.8 to 2.2."""
    out = _slide_one_node(box_hex((2, 2, 1), (2.0, 2.0, 1.0)), (1.6, 0.9, 0.95), [1.8, 1.1, 0.95],
                          np.arange(0.0, 0.4001, 0.02), extension=extension)
    return out["facet"], out["fn"]


def test_no_contact_beyond_the_master_edge_past_the_extension():
    x = 1.8 + np.arange(0.0, 0.4001, 0.02)
    facets, forces = _facets_beyond_the_edge(0.1)
    inside = x <= 2.0 + 1e-9
    beyond = x > 2.115  # past the extension: 0.1 x the mean master edge, 1.14 mm with the quads' diagonals
    assert np.all(facets[inside] >= 0) and np.all(forces[inside] > 0)
    assert np.all(facets[beyond] == -1) and np.all(forces[beyond] == 0)
    # in the extension the force fades without a jump: it falls step by step to nothing
    zone = ~inside & ~beyond
    assert zone.sum() == 5 and np.all(np.diff(forces[~inside]) <= 0) and forces[zone][-1] < 0.1 * forces[inside][-1]
    # without the limit the node is pushed by a surface that ends 0.2 mm before it
    facets, forces = _facets_beyond_the_edge(None)
    assert np.all(facets >= 0) and forces[-1] > 0


def test_coincident_nodes_warn_only_where_the_model_declares_no_interface():
    """Two blocks stacked node on node: a warning for a bare mesh, none once a contact (or a tie)
    declares the interface between them."""
    import warnings

    mesh = combine(block=(box_hex((2, 2, 1), (2.0, 2.0, 1.0)), (0, 0, 0)),
                   lid=(box_hex((2, 2, 1), (2.0, 2.0, 1.0)), (0, 0, 1.0)))
    with pytest.warns(UserWarning, match=r"9 pairs of coincident nodes belong to different parts"):
        Model.from_mesh(mesh, {"block": MAT, "lid": MAT}, fixed=SYMMETRY)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Model.from_mesh(mesh, {"block": MAT, "lid": MAT}, fixed=SYMMETRY,
                        contacts=[ContactPair("stack", slave="lid_zmin", master="block_zmax")])
        Model.from_mesh(mesh, {"block": MAT, "lid": MAT}, fixed=SYMMETRY, ties=[Tie("glue", "lid_zmin", "block_zmax")])


def _near(x, tris, point, within):
    """Indices of the triangles (their corner positions ``tris``) within ``within`` of ``point``."""
    return {t for t, (a, b, c) in enumerate(tris)
            if np.linalg.norm(point - closest_on_triangle_np(point, a, b, c) @ tris[t]) <= within}


def test_candidate_lists_miss_no_triangle_the_grid_cells_give():
    """A plate pressed into a tetrahedral block and slid across it (the grid is rebuilt as it
    goes), in two passes: with each slave's candidates cut to the triangles within reach of it at
    the grid's build, and only the master triangles and nodes around them updated, every state is
    bit for bit the one found with every triangle as a candidate and every master triangle and
    node updated. At every state, by brute force, each slave's list holds every triangle within
    reach of it at the last build and every triangle within the search distance of it now; the
    cut lists hold fewer triangles, the active sets fewer nodes."""
    def run(reach_scale, everything=False):
        mesh = combine(block=(box_tet((6, 6, 2), (6.0, 6.0, 2.0)), (0, 0, 0)),
                       plate=(box_hex((3, 3, 1), (3.0, 3.0, 1.0)), (0.5, 0.5, 2.05)))
        model = Model.from_mesh(mesh, {"block": MAT, "plate": MAT}, fixed=SYMMETRY,
                                bodies=[RigidBody("plate", part="plate", fixed_dofs=(0, 1, 2, 3, 4, 5))],
                                contacts=[ContactPair("top", slave="plate_zmin", master="block_zmax",
                                                      two_pass=True)])
        for cp in model.contacts:
            cp.reach = cp.reach * reach_scale
            if everything:  # every master node and triangle updated
                def all_active(cs, candidates, cp=cp):
                    cs.act_node, cs.act_tri = int_array(np.arange(cp.n_master)), int_array(np.arange(cp.n_tri))
                    cs.n_active = (cp.n_master, cp.n_tri)
                cp._set_active = all_active
        solver = Solver(model)
        out = []
        for k, dx in enumerate((0.0, 0.6, 1.2, 1.8)):
            ctrl = model.control().prescribe_body("plate", 2, -0.12).prescribe_body("plate", 0, dx)
            out.append(solver.solve_step(LoadStep(f"s{k}", ctrl, ramp_steps=200, tol_force=1e-5, tol_disp=1e-5)))
            x = mesh.nodes + out[-1].u
            for p, ps in zip(model.contacts, solver.state.contacts):
                start, items = ps.sl_start.to_numpy(), ps.sl_items.to_numpy()
                tris = p.master_nodes[p._tri_local]  # each triangle's corners as mesh nodes
                built = x.copy()  # the contact nodes where the last build saw them
                built[p.contact_nodes] = mesh.nodes[p.contact_nodes] + ps.u_build.to_numpy()
                for j, node in enumerate(p.slave_nodes):
                    listed = set(items[start[j]:start[j + 1]].tolist())
                    assert _near(x, x[tris], x[node], p.search) <= listed
                    if reach_scale == 1.0:
                        assert _near(built, built[tris], built[node], p.reach) <= listed
        return (out, [cs.n_builds for cs in solver.state.contacts],
                [int(cs.sl_start.to_numpy()[-1]) for cs in solver.state.contacts],
                [cs.n_active[0] / p.n_master for p, cs in zip(model.contacts, solver.state.contacts)])

    cut, builds, n_cut, active = run(1.0)
    whole, _, n_whole, _ = run(1e30, everything=True)
    assert min(builds) >= 3  # the slide rebuilt the grids and the lists
    assert all(a < 0.8 * b for a, b in zip(n_cut, n_whole))
    assert min(active) < 0.8
    for a, b in zip(cut, whole):
        assert a.n_steps == b.n_steps
        assert np.array_equal(a.u, b.u)
        for name in ("top", "top:reverse"):
            for key in ("normal_force", "gap", "master_force"):
                assert np.array_equal(a.contact[name][key], b.contact[name][key])


def test_a_pass_with_no_candidates_updates_no_master_node():
    """A plate far above the block: no slave has a candidate, no master node is active, and every
    force is zero."""
    mesh = combine(block=(box_hex((3, 3, 1), (3.0, 3.0, 1.0)), (0, 0, 0)),
                   plate=(box_hex((2, 2, 1), (3.0, 3.0, 1.0)), (0, 0, 6.0)))
    model = Model.from_mesh(mesh, {"block": MAT, "plate": MAT}, fixed=SYMMETRY,
                            bodies=[RigidBody("plate", part="plate", fixed_dofs=(0, 1, 2, 3, 4, 5))],
                            contacts=[ContactPair("top", slave="plate_zmin", master="block_zmax", two_pass=True)])
    solver = Solver(model)
    solver.advance(20)
    for cs in solver.state.contacts:
        assert cs.n_active == (0, 0)
        assert int(cs.sl_start.to_numpy()[-1]) == 0
    res = solver._contact_results(solver.state.node_u.to_numpy())
    for r in res.values():
        assert not r["normal_force"].any() and not r["master_force"].any()
