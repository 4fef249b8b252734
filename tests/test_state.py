"""The Model is constant and every changing array is in a State: two solvers on one model do not
interfere (step by step and increment by increment, with their own materials in force), and a
State's snapshot restores it bit for bit in another solver."""

from __future__ import annotations

import dataclasses

import numpy as np

from helpers import combine
from tiknee.materials import NeoHookean
from tiknee.mesh import box_hex
from tiknee.solver import ContactPair, FixedDofs, LoadStep, Model, RigidBody, Solver, Springs

MAT = NeoHookean(E=10.0, nu=0.3, density=1e-9)


def _model():
    """A layer pressed by a rigid indenter (contact, a rigid body), with springs on the layer's top."""
    mesh = combine(layer=(box_hex((4, 4, 2), (4.0, 4.0, 2.0)), (0, 0, 0)),
                   indenter=(box_hex((2, 2, 1), (2.0, 2.0, 1.0)), (1.0, 1.0, 2.01)))
    top = mesh.surfaces["layer_zmax"].nodes[:4]
    return Model.from_mesh(mesh, {"layer": MAT, "indenter": MAT}, fixed=[FixedDofs("layer_zmin")],
                           bodies=[RigidBody("indenter", part="indenter", fixed_dofs=(0, 1, 3, 4, 5))],
                           springs=[Springs("ground", nodes_a=top, stiffness=0.5)],
                           contacts=[ContactPair("press", slave="layer_zmax", master="indenter_zmin")])


def _step(model, force, soft=False):
    ctrl = model.control().set_body_load("indenter", force=(0.0, 0.0, -force))
    if soft:  # the layer half as stiff from this step on (a Control's materials; softer, so the
        # time step of the reference material stays stable, as the knee's ligaments are built stiffest)
        ctrl.materials["layer"] = dataclasses.replace(MAT, E=5.0)
    return LoadStep(f"{force:g} N", ctrl, tol_force=1e-5, ramp_steps=100)


def _fields(res) -> dict:
    return {"u": res.u, "body": res.body["u"], "spring": res.spring_force,
            "fn": res.contact["press"]["normal_force"], "n_steps": np.array(res.n_steps)}


def _assert_same(a: dict, b: dict) -> None:
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_two_solvers_on_one_model_do_not_interfere_step_by_step():
    """Solver A takes 4 N then 8 N; between its steps solver B is made on the same model and solves
    12 N with a softer layer. A's results equal those of a solver alone on a model of its own."""
    alone = Solver(_model())
    ref = [_fields(alone.solve_step(_step(alone.model, f))) for f in (4.0, 8.0)]
    model = _model()
    a = Solver(model)
    first = _fields(a.solve_step(_step(model, 4.0)))
    b = Solver(model)  # a new solver no longer resets the model's bodies and contacts
    soft = _fields(b.solve_step(_step(model, 12.0, soft=True)))
    second = _fields(a.solve_step(_step(model, 8.0)))
    _assert_same(ref[0], first)
    _assert_same(ref[1], second)
    # B's own answer is its own: a softer layer under a larger load, not A's
    assert not np.array_equal(soft["u"], second["u"])
    assert a.model is b.model and a.state is not b.state


def test_two_solvers_on_one_model_do_not_interfere_increment_by_increment():
    """Increments of two solvers on one model, interleaved one by one (6 N on the first, 12 N on
    the second), give each the history it has on a model of its own."""
    def history(solvers, n=300):
        out = [[] for _ in solvers]
        for k, s in enumerate(solvers):
            s._control = _step(s.model, 6.0 * (k + 1)).control
            s._set_control(s._control)
        for _ in range(n):
            for k, s in enumerate(solvers):
                s._increment(1.0, 1.0)
                out[k].append(s.state.node_u.to_numpy()[-1].copy())
        return [np.array(h) for h in out]

    model = _model()
    both = history([Solver(model), Solver(model)])
    separate = history([Solver(_model()), Solver(_model())])
    assert np.array_equal(both[0], separate[0]) and np.array_equal(both[1], separate[1])
    assert not np.array_equal(both[0], both[1])  # the two loads differ, so do the histories


def test_a_snapshot_restores_the_state_in_another_solver_bit_for_bit():
    """A snapshot after 4 N (soft layer in force) restored into a new solver on the same model
    continues to 8 N exactly as the solver that took it; its keys are the documented format."""
    model = _model()
    a = Solver(model)
    a.solve_step(_step(model, 4.0, soft=True))
    snap = a.snapshot()
    assert {"state/node_u", "state/node_v", "state/node_f", "state/node_fprev", "state/node_r",
            "state/params/layer", "body/rb_u", "body/rb_v", "body/rb_w", "body/rb_R", "contact/0/lambda",
            "damping/sums", "control/node_force", "control/node_u", "control/body_load", "control/body_u",
            "clock"} == set(snap)
    # the layer's kernel parameters in force are the soft step's, not the reference material's
    assert not np.array_equal(snap["state/params/layer"], model.group("layer").params.to_numpy())
    b = Solver(model)
    b.restore(snap)
    # the next step names no material for the layer: the soft one stays in force in both
    cont_a, cont_b = (_fields(s.solve_step(_step(model, 8.0))) for s in (a, b))
    _assert_same(cont_a, cont_b)
