"""A diverging or non-converging run stops with a message naming the step and the worst element,
and keeps the steps that had converged."""

import numpy as np
import pytest

from helpers import box
from tiknee.materials import NeoHookean, TransverselyIsotropic
from tiknee.solver import DivergenceError, FixedDofs, LoadStep, Model, NotConvergedError, Solver


def _model():
    mesh = box("hexahedron", (2, 2, 2), (2.0, 2.0, 2.0))
    return mesh, Model.from_mesh(mesh, {"block": NeoHookean(10.0, 0.3, 1e-9)}, fixed=[FixedDofs("zmin")])


def test_divergence_names_step_and_element_and_keeps_converged_steps():
    mesh, model = _model()
    solver = Solver(model)
    ok = solver.solve_step(LoadStep("small", model.control().add_total_force("zmax", [0, 0, -0.1]), ramp_steps=50))
    solver.dt = 3.0 * model.dt  # beyond the stability limit
    with pytest.raises(DivergenceError) as info:
        solver.solve_step(LoadStep("unstable", model.control().add_total_force("zmax", [0, 0, -0.2]), ramp_steps=50))
    msg = str(info.value)
    assert "step 'unstable'" in msg and "part 'block' element" in msg and "time" in msg
    assert [r.name for r in info.value.results] == ["small"]
    assert info.value.results[0] is ok


def test_non_convergence_reports_residual_and_keeps_converged_steps():
    mesh, model = _model()
    solver = Solver(model)
    solver.solve_step(LoadStep("first", model.control().add_total_force("zmax", [0, 0, -0.1]), ramp_steps=50))
    with pytest.raises(NotConvergedError, match=r"step 'second' did not converge in 60 increments: residual") as info:
        solver.solve_step(LoadStep("second", model.control().add_total_force("zmax", [0, 0, -0.2]), ramp_steps=50,
                                   max_steps=60))
    assert [r.name for r in info.value.results] == ["first"]


def test_fibre_and_step_input_errors():
    mesh = box("hexahedron", (1, 1, 1), (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="part 'block': material TransverselyIsotropic needs a fibre"):
        Model.from_mesh(mesh, {"block": TransverselyIsotropic(1e-9)})
    with pytest.raises(ValueError, match=r"fibre of elements \[0\] is zero or NaN"):
        Model.from_mesh(mesh, {"block": TransverselyIsotropic(1e-9)}, fibres={"block": np.full((1, 3), np.nan)})
    _, model = _model()
    with pytest.raises(ValueError, match=r"LoadStep 'x'.tol_force"):
        LoadStep("x", model.control(), tol_force=0.0)


def test_results_are_identical_run_to_run():
    mesh, model = _model()
    ctrl = model.control().add_total_force("zmax", [0.05, 0, -0.1])
    a = Solver(model).solve_step(LoadStep("a", ctrl, ramp_steps=50))
    b = Solver(model).solve_step(LoadStep("a", ctrl, ramp_steps=50))
    assert a.n_steps == b.n_steps
    assert np.array_equal(a.u, b.u)


def test_nan_load_is_refused_before_running():
    mesh, model = _model()
    ctrl = model.control()
    ctrl.node_force[3, 1] = np.nan
    solver = Solver(model)
    with pytest.raises(ValueError, match=r"Control.node_force is NaN or infinite at nodes \[3\]"):
        solver.solve_step(LoadStep("bad", ctrl))
    assert solver.results == []


def _loaded_block():
    """A 4 mm block on its base, 10 N on its top, a solver set to that load; and its free nodes."""
    mesh = box("hexahedron", (4, 4, 4), (4.0, 4.0, 4.0))
    model = Model.from_mesh(mesh, {"block": NeoHookean(1.0, 0.3, 1e-9)}, fixed=[FixedDofs("zmin")])
    ctrl = model.control().add_total_force("zmax", np.array([0.0, 0.0, -10.0]))
    solver = Solver(model)
    solver._set_control(ctrl)
    return model, ctrl, solver, model.node_free_np.all(axis=1)


def test_a_residual_spread_over_many_nodes_is_caught_by_the_net_force_test():
    """A uniform residual d on n free nodes has norm d sqrt(n) but sum d n: the part's net residual
    sets the measured residual, so a state far from balance cannot pass on its small norm."""
    model, ctrl, solver, free = _loaded_block()
    r = np.zeros((model.n_nodes, 3))
    d = 1e-3
    r[free, 2] = d
    solver.state.node_r.from_numpy(r)
    residual = solver._measure(ctrl, np.zeros((model.n_nodes, 3)))[0]
    f_scale = np.linalg.norm(ctrl.node_force)
    n = int(free.sum())
    assert residual == pytest.approx(d * n / f_scale, rel=1e-12)
    assert residual > 5 * d * np.sqrt(n) / f_scale  # the norm alone would have been this small


def test_a_residual_couple_is_caught_by_the_net_moment_test():
    """A residual couple (+d and -d in x on the top layer and on the lowest free layer) has no net
    force and a small norm; the part's net residual moment about its centroid sets the moment
    residual."""
    model, ctrl, solver, free = _loaded_block()
    x = model.nodes_np
    r = np.zeros((model.n_nodes, 3))
    d = 1e-2
    r[free & np.isclose(x[:, 2], 4.0), 0] = d
    r[free & np.isclose(x[:, 2], 1.0), 0] = -d
    solver.state.node_r.from_numpy(r)
    residual, m_res = solver._measure(ctrl, np.zeros((model.n_nodes, 3)))[:2]
    own = free
    xc = x[own] - x[own].mean(axis=0)
    moment = np.linalg.norm(np.cross(xc, r[own]).sum(axis=0))
    assert np.allclose(r[own].sum(axis=0), 0.0, atol=1e-15) and moment > 0
    # the moment scale: the applied force norm (no reactions in r, no bodies) times the model's diagonal
    assert m_res == pytest.approx(moment / (np.linalg.norm(ctrl.node_force) * solver.balance.diag), rel=1e-12)
    assert m_res > residual  # the couple, not the residual norm, keeps this state from passing


def test_stall_test_compares_the_last_window_with_the_one_before():
    """A step is judged stalled only when its residual stopped falling, not when it is still
    falling back toward a low value it passed right after the ramp."""
    from tiknee.solver.convergence import stalled as _stalled

    w = 1000
    checks = range(0, 5001, 50)
    flat = [(i, 1e-2 * (1.0 + 0.01 * np.sin(i))) for i in checks]
    assert not _stalled(flat[:20], 950, w)  # under two windows of history: never stalled
    assert _stalled(flat, 5000, w)
    # as a deformable-bone knee state did: a dip to 5e-3 right after the ramp, up to 5e-2, then
    # falling by 20 % per window, still above the dip when judged: progressing, not stalled
    dip = [(i, 5e-3 if i <= 200 else 5e-2 * 0.8 ** (i / w)) for i in checks if i <= 2000]
    assert not _stalled(dip, 2000, w)
    # the lowest residual of the last window is not 5 % below the lowest of the one before (the
    # dip): a test on the lowest residuals would have stopped it here
    assert min(r for i, r in dip if i > 1000) > 0.95 * min(r for i, r in dip if 0 < i <= 1000)
    # noise around a flat level, with the same dip: stalled
    assert _stalled([(i, 5e-3 if i <= 200 else r) for i, r in flat], 5000, w)


def _block_on_ground_springs(k=1e3):
    from tiknee.materials import StVenantKirchhoff
    from tiknee.solver import RigidBody, Springs

    mesh = box("hexahedron", (1, 1, 1), (1.0, 1.0, 1.0))
    springs = [Springs("ground", nodes_a=mesh.node_sets["zmin"], stiffness=k, rest_length=0.0)]
    return Model.from_mesh(mesh, {"block": StVenantKirchhoff(100.0, 0.3, 1e-9)}, springs=springs,
                           bodies=[RigidBody("b", part="block")])


def test_energy_blow_up_without_an_inverted_element_is_divergence():
    """A rigid block on springs has no element to invert and, started beyond the stability limit,
    grows without reaching NaN before the time-step re-check steadies it: only the energy balance
    sees it (it used to run on to a plain NotConvergedError with a residual of 1e50)."""
    model = _block_on_ground_springs()
    solver = Solver(model)
    ok = solver.solve_step(LoadStep("small", model.control().set_body_load("b", force=(0, 0, 0.5)), ramp_steps=50))
    assert ok.energy_rise < 0.05  # a stable step creates no energy
    from tiknee.solver import FixedDamping

    solver.damping, solver.dt = FixedDamping(0.0), 3.0 * model.dt  # undamped, so the blow-up's energy stays
    with pytest.raises(DivergenceError) as info:
        solver.solve_step(LoadStep("pull", model.control().set_body_load("b", force=(0, 0, 1.0)), ramp_steps=50,
                                   max_steps=20_000))
    msg = str(info.value)
    assert "step 'pull'" in msg and "energy blow-up" in msg and "came from nowhere" in msg
    assert "slaved to body 'b', springs 'ground'" in msg  # the fastest node, where it belongs
    assert [r.name for r in info.value.results] == ["small"]


def test_a_mechanism_is_not_taken_for_a_blow_up_and_its_node_is_named():
    """A free block pushed by a net force accelerates without limit but creates no energy (its
    kinetic energy is the work done): not converged, naming the node that ran away."""
    mesh = box("hexahedron", (1, 1, 1), (1.0, 1.0, 1.0))
    model = Model.from_mesh(mesh, {"block": NeoHookean(10.0, 0.3, 1e-9)})
    solver = Solver(model)
    with pytest.raises(NotConvergedError, match=r"largest displacement .* mm at node \d+ \(part 'block'\).*mechanism"):
        solver.solve_step(LoadStep("free", model.control().add_total_force("zmax", [0, 0, 1.0]), ramp_steps=50,
                                   max_steps=3000))


def test_the_spring_that_sets_the_time_step_is_named():
    """A stiff spring on a light node sets the step: the report names it, not the element the
    spring pulls on, and gives no element length or wave speed for it."""
    from tiknee.solver import Springs

    mesh = box("hexahedron", (2, 2, 2), (2.0, 2.0, 2.0))
    mat = {"block": NeoHookean(10.0, 0.3, 1e-9)}
    soft = Model.from_mesh(mesh, mat, fixed=[FixedDofs("zmin")])
    corner = [int(mesh.node_sets["zmax"][0])]
    stiff = Model.from_mesh(mesh, mat, fixed=[FixedDofs("zmin")],
                            springs=[Springs("stiff", nodes_a=corner, stiffness=1e4, rest_length=0.0)])
    assert stiff.dt < 0.1 * soft.dt
    assert stiff.time_step.controlling.startswith("spring 0 of set 'stiff'")
    assert "length" not in stiff.time_step.summary().splitlines()[0]
    assert soft.time_step.controlling.startswith("part 'block' element")
    g = soft.groups[0]
    k = int(soft.time_step.controlling.split("element ")[1].split()[0])
    assert soft.time_step.length == pytest.approx(g.ref["length"][k])  # the named element's own length


def test_the_residual_screen_finds_the_first_converged_check_of_a_finer_interval():
    """The screen (the equilibrium test alone, every ``screen_every`` increments) passes the state
    to the full check, which ends the step where full checks at that interval would: same
    increment, same displacements (the displacement test left loose, since the screen takes it
    over a shorter interval)."""
    mesh, model = _model()
    ctrl = model.control().add_total_force("zmax", [0.05, 0, -0.1])
    kw = dict(ramp_steps=50, tol_disp=1.0)
    regular = Solver(model).solve_step(LoadStep("a", ctrl, **kw))
    fine = Solver(model).solve_step(LoadStep("a", ctrl, check_every=5, **kw))
    screened = Solver(model).solve_step(LoadStep("a", ctrl, screen_every=5, **kw))
    assert regular.n_steps % 50 == 0 and fine.n_steps < regular.n_steps  # the finer checks end it earlier
    assert screened.n_steps == fine.n_steps and np.array_equal(screened.u, fine.u)
    assert screened.residual <= 1e-6 and screened.converged
    with pytest.raises(ValueError, match=r"LoadStep 'x'.screen_every = 0"):
        LoadStep("x", ctrl, screen_every=0)
