"""Creep jumps (tiknee.solver.creep): the weights that extend a body's motion, a jump's move, its
undoing, and on the prestrained coarse knee the same equilibrium in fewer increments, resumed alike."""

import numpy as np
import pytest

from helpers import box
from tiknee.materials import StVenantKirchhoff
from tiknee.solver import FixedDofs, Model, RigidBody, Solver
from tiknee.solver import creep

MAT = StVenantKirchhoff(100.0, 0.3, 1e-9)


def _block():
    """A 2 x 2 x 4 block on a fixed base, its top face slaved to a body whose flexion is held."""
    mesh = box("hexahedron", (2, 2, 4), (4.0, 4.0, 8.0))
    model = Model.from_mesh(mesh, {"block": MAT}, fixed=[FixedDofs("zmin")],
                            bodies=[RigidBody("top", nodes="zmax", ref_point=(2.0, 2.0, 9.0), fixed_dofs=(3,))])
    return mesh, model


def test_the_weights_are_harmonic_between_the_body_and_the_fixed_base():
    """Between a body on the top face and a fixed bottom face, every layer of a regular block
    has as many graph edges up as down, so the harmonic weights rise linearly, layer by layer."""
    mesh, model = _block()
    w = creep.harmonic_weights(model, 0)
    z = mesh.nodes[:, 2]
    assert np.allclose(w, z / 8.0, atol=1e-12)


def test_a_jump_moves_the_body_and_its_tissue_and_stops_them():
    mesh, model = _block()
    solver = Solver(model)
    ctrl = model.control().set_body_load("top", force=(0.5, -0.3, 0.0))
    solver._set_control(ctrl)
    solver.advance(200)
    jump = creep.CreepJump(model)
    assert jump.bodies == [0] and list(jump.dofs[0]) == [0, 1, 2, 4, 5]
    q, g, refs, u, x = jump._coarse(solver)
    R_before = solver.state.bodies.to_numpy()["R"][0]
    dq = np.array([0.01, -0.02, 0.003, 0.002, -0.001])  # x, y, z, rotations about y and z
    jump._jump(solver, dq, refs, u, x)
    s = solver.state
    body = s.bodies.to_numpy()
    assert np.allclose(body["u"][0] - q[:3], dq[:3], atol=1e-15)
    assert np.allclose(body["R"][0], creep._rotation(np.array([0.0, dq[3], dq[4]])) @ R_before, atol=1e-15)
    own = model.node_body_np == -1
    t, th = dq[:3], np.array([0.0, dq[3], dq[4]])
    moved = jump.weights[0][:, None] * (t + np.cross(th, x - refs[0])) * model.node_free_np
    assert np.allclose(s.node_u.to_numpy()[own], (u + moved)[own], atol=1e-15)
    assert not s.node_v.to_numpy().any() and not s.bodies.rb_v.to_numpy().any()
    # the top face follows the body: each node where the body's pose puts it
    from scipy.spatial.transform import Rotation

    top = mesh.node_sets["zmax"]
    R = Rotation.from_rotvec(body["rotation"][0]).as_matrix()
    ref = np.array([2.0, 2.0, 9.0])
    placed = ref + body["u"][0] + (mesh.nodes[top] - ref) @ R.T
    assert np.allclose(mesh.nodes[top] + s.node_u.to_numpy()[top], placed, atol=1e-12)


def test_a_jump_that_does_not_lower_the_residual_is_undone():
    """The residual three checks after a jump is compared with the one before it: higher, and
    the state is the snapshot taken before the jump again, bit for bit, and the step jumps no more."""
    mesh, model = _block()
    solver = Solver(model)
    solver._set_control(model.control().set_body_load("top", force=(0.5, -0.3, 0.0)))
    solver.advance(100)
    jump = creep.CreepJump(model)
    snap = solver.snapshot()
    q, g, refs, u, x = jump._coarse(solver)
    jump.guard = (100, 1e-3, snap)
    jump._jump(solver, np.full(5, 0.01), refs, u, x)
    solver.advance(50)
    jump.observe(solver, 100 + (creep.GUARD - 1) * 50, 1.0, 50, 1e-4)  # too early to judge
    assert jump.guard is not None
    jump.observe(solver, 100 + creep.GUARD * 50, 2e-3, 50, 1e-4)
    assert jump.off and jump.undone == 1 and jump.guard is None
    now = solver.snapshot()
    for k in ("state/node_u", "state/node_v", "body/rb_u", "body/rb_R"):
        assert np.array_equal(now[k], snap[k]), k
    jump.observe(solver, 400, 1.0, 50, 1e-4)
    assert not jump.history  # off: nothing more is watched this step
    jump.start()
    assert not jump.off and jump.undone == 0


def test_a_kept_jump_is_not_undone():
    mesh, model = _block()
    solver = Solver(model)
    solver._set_control(model.control().set_body_load("top", force=(0.5, -0.3, 0.0)))
    jump = creep.CreepJump(model)
    snap = solver.snapshot()
    jump.guard = (100, 1e-3, snap)
    jump.observe(solver, 100 + creep.GUARD * 50, 5e-4, 50, 1e-4)
    assert jump.guard is None and not jump.off and jump.undone == 0
    assert len(jump.history) == 1  # watching again from this check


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
