"""Creep jumps (tiknee.solver.creep): the weights that extend a body's motion, a jump's move, its
undoing, and on the prestrained coarse knee the same equilibrium in fewer increments, resumed alike."""

import numpy as np
import pytest

from helpers import box
from tiknee.materials import StVenantKirchhoff
from tiknee.solver import FixedDofs, LoadStep, Model, RigidBody, Solver
from tiknee.solver import creep
from tiknee.solver.rigid import rotation_from_vector_np

MAT = StVenantKirchhoff(100.0, 0.3, 1e-9)


def _block(slide=False):
    """A 2 x 2 x 4 block on a fixed base, its top face slaved to a body whose flexion is held
    (with ``slide``: the ymax face's free nodes below the top slid on it along z)."""
    mesh = box("hexahedron", (2, 2, 4), (4.0, 4.0, 8.0))
    slid = None
    if slide:
        ymax, fixed = mesh.node_sets["ymax"], np.union1d(mesh.node_sets["zmax"], mesh.node_sets["zmin"])
        slid = np.setdiff1d(ymax, fixed)
    body = RigidBody("top", nodes="zmax", ref_point=(2.0, 2.0, 9.0), fixed_dofs=(3,), slide_nodes=slid)
    model = Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("zmin")], bodies=[body])
    return mesh, model


def _moving(model, seed=0):
    """A solver whose state is off the reference: the body turned by 0.2 rad and moving, every node
    displaced and moving (seeded)."""
    rng = np.random.default_rng(seed)
    solver = Solver(model)
    s = solver.state
    s.node_u.from_numpy(1e-3 * rng.standard_normal((model.n_nodes, 3)) * model.node_free_np)
    s.node_v.from_numpy(rng.standard_normal((model.n_nodes, 3)) * model.node_free_np)
    s.bodies.rb_u.from_numpy(np.array([[0.01, -0.02, 0.005]]))
    s.bodies.rb_R.from_numpy(rotation_from_vector_np(np.array([0.0, 0.15, -0.12]))[None])
    s.bodies.rb_v.from_numpy(np.array([[1.0, 2.0, 3.0]]))
    s.bodies.rb_w.from_numpy(np.array([[0.0, 0.5, -0.5]]))
    model.bodies.place_members(s.bodies, model.node_X, s.node_u, s.node_v)
    return solver


def test_the_weights_are_harmonic_between_the_body_and_the_fixed_base():
    """Between a body on the top face and a fixed bottom face, every layer of a regular block
    has as many graph edges up as down, so the harmonic weights rise linearly, layer by layer."""
    mesh, model = _block()
    w = creep.harmonic_weights(model, 0)
    assert np.allclose(w, mesh.nodes[:, 2] / 8.0, atol=1e-12)


def test_a_piece_the_body_does_not_reach_takes_no_weight():
    """A second block joined to nothing (no body, no fixed node) takes 0, and the first block's
    weights are those of the block alone (a singular solve would spread NaN over both)."""
    from helpers import combine

    one = box("hexahedron", (2, 2, 4), (4.0, 4.0, 8.0))
    mesh = combine(a=(one, (0.0, 0.0, 0.0)), b=(one, (10.0, 0.0, 0.0)))
    model = Model.from_mesh(mesh, {"a": MAT, "b": MAT}, fixed=[FixedDofs("a_zmin")],
                            bodies=[RigidBody("top", nodes="a_zmax", ref_point=(2.0, 2.0, 9.0))])
    w = creep.harmonic_weights(model, 0)
    a, b = mesh.part_nodes("a"), mesh.part_nodes("b")
    assert np.all(np.isfinite(w)) and not w[b].any()
    assert np.allclose(w[a], mesh.nodes[a, 2] / 8.0, atol=1e-12)


def test_a_jump_moves_the_body_its_slid_nodes_and_its_tissue_and_stops_them():
    mesh, model = _block(slide=True)
    solver = _moving(model)
    jump = creep.CreepJump(model)
    assert jump.bodies == [0] and list(jump.dofs[0]) == [0, 1, 2, 4, 5]
    s = solver.state
    host, body = s.to_numpy(), s.bodies.to_numpy()
    q, g, refs, x = jump._coarse(model, host, body)
    assert np.allclose(q, np.r_[body["u"][0], body["rotation"][0][1:]], atol=1e-15)
    dq = np.array([0.01, -0.02, 0.003, 0.002, -0.001])  # x, y, z, rotations about y and z
    jump._jump(solver, dq, refs, host["u"], x)
    after = s.bodies.to_numpy()
    assert np.allclose(after["u"][0] - body["u"][0], dq[:3], atol=1e-15)
    turn = rotation_from_vector_np(np.array([0.0, dq[3], dq[4]]))
    assert np.allclose(after["R"][0], turn @ body["R"][0], atol=1e-14)  # turned in the spatial frame
    u = s.node_u.to_numpy()
    rigid = dq[:3] + np.cross(np.r_[0.0, dq[3:]], x - refs[0])
    own = model.node_body_np == -1
    moved = jump.weights[0][:, None] * rigid * model.node_free_np
    assert np.allclose(u[own], (host["u"] + moved)[own], atol=1e-15)
    slid = model.bodies.slid_nodes
    assert slid.size and np.allclose(u[slid], (host["u"] + rigid)[slid], atol=1e-15)  # their offset kept
    assert not s.node_v.to_numpy().any() and not s.bodies.rb_v.to_numpy().any() and not s.bodies.rb_w.to_numpy().any()
    top = mesh.node_sets["zmax"]  # the slaved face where the body's new pose puts it
    ref = np.array([2.0, 2.0, 9.0])
    placed = ref + after["u"][0] + (mesh.nodes[top] - ref) @ after["R"][0].T
    assert np.allclose(mesh.nodes[top] + u[top], placed, atol=1e-12)


def test_the_secant_jumps_to_its_root_and_only_where_it_may(monkeypatch):
    """Checks whose coarse residual falls as a line along the motion: the jump lands on the
    root. No jump with fewer than HISTORY checks, a residual at or below JUMP_ABOVE x tol, a
    residual that does not fall as a line, a root beyond MAX_STEP or behind, or no motion."""
    mesh, model = _block()
    solver = _moving(model)
    jump = creep.CreepJump(model)
    d = np.array([3.0, -1.0, 0.5, 0.01, 0.02])
    d /= np.linalg.norm(d)
    made = []
    monkeypatch.setattr(jump, "_jump", lambda solver, dq, refs, u, x: made.append(dq))

    def feed(work, along=None, residual=1.0, tol=1e-3):
        jump.start()
        made.clear()
        along = np.arange(len(work), dtype=float) if along is None else along
        for k, (a, p) in enumerate(zip(along, work)):
            monkeypatch.setattr(jump, "_coarse", lambda *_, a=a, p=p: (a * d, p * d, [np.zeros(3)], None))
            jump.observe(solver, 100 * (k + 1), residual, 50, tol, {"u": None}, {})
        return made

    assert not feed([10.0, 8.0, 6.0, 4.0, 2.0])  # five checks: too few
    root = feed([12.0, 10.0, 8.0, 6.0, 4.0, 2.0])  # the line crosses zero one step past the last check
    assert len(root) == 1 and np.allclose(root[0], 1.0 * d)
    assert not feed([12.0, 10.0, 8.0, 6.0, 4.0, 2.0], residual=1e-2, tol=1e-3)  # not above 10 x tol
    assert not feed([12.0, 2.0, 10.0, 4.0, 9.0, 2.0])  # no straight fall
    assert not feed([12.0, 11.8, 11.6, 11.4, 11.2, 11.0])  # its root 55 on, the motion 5: beyond MAX_STEP x it
    assert not feed([-2.0, -4.0, -6.0, -8.0, -10.0, -12.0])  # the root behind
    assert not feed([12.0, 10.0, 8.0, 6.0, 4.0, 2.0], along=np.zeros(6))  # no motion


def test_a_jump_that_does_not_lower_the_residual_is_undone():
    """The residual three checks after a jump is compared with the one before it: higher, and
    the state is the snapshot taken before the jump again, bit for bit, and the step jumps no more."""
    mesh, model = _block()
    solver = _moving(model)
    jump = creep.CreepJump(model)
    snap = solver.snapshot()
    host, body = solver.state.to_numpy(), solver.state.bodies.to_numpy()
    q, g, refs, x = jump._coarse(model, host, body)
    jump.guard = (100, 1e-3, snap)
    jump._jump(solver, np.full(5, 0.01), refs, host["u"], x)
    solver.advance(50)
    jump.observe(solver, 100 + (creep.GUARD - 1) * 50, 1.0, 50, 1e-4, host, body)  # too early to judge
    assert jump.guard is not None
    jump.observe(solver, 100 + creep.GUARD * 50, 2e-3, 50, 1e-4, host, body)
    assert jump.off and jump.undone == 1 and jump.guard is None
    now = solver.snapshot()
    for k in ("state/node_u", "state/node_v", "body/rb_u", "body/rb_R", "body/rb_v"):
        assert np.array_equal(now[k], snap[k]), k
    jump.observe(solver, 400, 1.0, 50, 1e-4, host, body)
    assert not jump.history  # off: nothing more is watched this step
    jump.start()
    assert not jump.off and jump.undone == 0


def test_a_kept_jump_is_not_undone():
    mesh, model = _block()
    solver = _moving(model)
    jump = creep.CreepJump(model)
    jump.guard = (100, 1e-3, solver.snapshot())
    before = solver.state.to_numpy()["u"]
    jump.observe(solver, 100 + creep.GUARD * 50, 5e-4, 50, 1e-4, solver.state.to_numpy(),
                 solver.state.bodies.to_numpy())
    assert jump.guard is None and not jump.off and jump.undone == 0
    assert len(jump.history) == 1 and np.array_equal(solver.state.to_numpy()["u"], before)


def test_a_model_without_a_free_body_solves_with_creep_jumps_on():
    """Nothing to jump: the step solves as without them (the same answer, bit for bit)."""
    mesh = box("hexahedron", (2, 2, 2), (4.0, 4.0, 4.0))
    model = Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("zmin")])
    ctrl = model.control().add_traction(mesh.surfaces["zmax"], mesh.nodes, np.array([0.0, 0.0, 0.01]))
    out = [Solver(model).solve_step(LoadStep("pull", ctrl, ramp_steps=100, tol_force=1e-6, tol_disp=1e-6,
                                             creep_jumps=jumps)) for jumps in (False, True)]
    assert out[1].creep_jumps == 0 and out[1].n_steps == out[0].n_steps
    assert np.array_equal(out[1].u, out[0].u)


@pytest.mark.slow
def test_creep_jumps_on_the_prestrained_coarse_knee(tmp_path):
    """The 3 mm knee with its collaterals 3 % short creeps from the unloaded knee (about 13 000
    increments to 5e-3 at 0 N m without jumps). With jumps its 0 N m state ends in the same
    equilibrium test in a fraction of them: the compartment forces within 5 N of the run without
    (a state converged to a relative residual of 5e-3 lands a few N apart along the knee's soft
    mode however it gets there: docs/diagnosis.md measured up to 10.7 N between a cold and a warm
    start). Interrupted after its first state and resumed, the sweep repeats the uninterrupted
    one bit for bit."""
    import dataclasses

    import h5py

    from tiknee.io.runfile import RunFile
    from tiknee.knee.scenario import SweepScenario
    from tiknee.knee.sweep import run_sweep
    from tiknee.post.compartments import compartment_curves

    base = SweepScenario(element_size=3.0, moments_nm=(0.0, 4.0), max_steps=15_000, tol_force=5e-3)
    mats = dataclasses.replace(base.model.materials, collateral_prestrain=0.03)
    jumps = dataclasses.replace(base, model=dataclasses.replace(base.model, materials=mats))
    assert jumps.creep_jumps  # the default
    plain = dataclasses.replace(jumps, creep_jumps=False)
    runs = {}
    for name, sc in (("plain", plain), ("jumps", jumps)):
        run_sweep(sc, tmp_path / f"{name}.h5", progress=False)
        with RunFile(tmp_path / f"{name}.h5") as rf:
            runs[name] = ([rf.state_attrs(i) for i in range(rf.n_states)], compartment_curves(rf))
    (a_plain, c_plain), (a_jumps, c_jumps) = runs["plain"], runs["jumps"]
    assert a_plain[0]["creep_jumps"] == 0 and a_jumps[0]["creep_jumps"] >= 1
    assert a_jumps[0]["n_steps"] < a_plain[0]["n_steps"] / 2
    for k in ("medial_force", "lateral_force"):
        assert np.abs(getattr(c_jumps, k) - getattr(c_plain, k)).max() < 5.0, k
    run_sweep(jumps, tmp_path / "resumed.h5", progress=False, stop_after=1)
    run_sweep(jumps, tmp_path / "resumed.h5", resume=True, progress=False)
    with h5py.File(tmp_path / "jumps.h5") as a, h5py.File(tmp_path / "resumed.h5") as b:
        for i in ("0000", "0001"):
            assert np.array_equal(a[f"states/{i}/u"][()], b[f"states/{i}/u"][()]), i
            for k in ("n_steps", "creep_jumps", "creep_undone"):
                assert a[f"states/{i}"].attrs[k] == b[f"states/{i}"].attrs[k], (i, k)
