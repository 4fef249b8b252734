"""Small loops on one thread (tiknee.solver.launch): the rule, and bitwise the same results."""

import numpy as np
import pytest

from helpers import combine
from tiknee.materials import NeoHookean, StVenantKirchhoff, TransverselyIsotropic
from tiknee.mesh import box_hex, box_tet
from tiknee.solver import ContactPair, FixedDofs, LoadStep, Model, RigidBody, Solver, Springs, Tie
from tiknee.solver import launch


def test_serial_loop_rule(monkeypatch):
    monkeypatch.setattr(launch, "LOOPS", "auto")
    # two threads here: one thread wins while half the work is below the parallel start (100 us)
    assert launch.serial_loop(168, 200.0)  # a ligament: 34 us of work
    assert not launch.serial_loop(9266, 200.0)  # the femoral cartilage: 1.9 ms
    monkeypatch.setattr(launch, "LOOPS", "parallel")
    assert not launch.serial_loop(1, 1.0)
    monkeypatch.setattr(launch, "LOOPS", "serial")
    assert launch.serial_loop(10**9, 1e3)
    monkeypatch.setattr(launch, "LOOPS", "sometimes")
    with pytest.raises(ValueError, match="TIKNEE_LOOPS"):
        launch.serial_loop(1, 1.0)


def _model():
    """Every per-increment kernel with a serial variant: T4, H8 and H8R (transversely isotropic)
    groups, a mortar tie, a rigid plate in two-pass contact, springs to ground."""
    mesh = combine(bottom=(box_hex((4, 4, 2), (3.0, 3.0, 2.0)), (0, 0, 0)),
                   top=(box_tet((3, 3, 2), (3.0, 3.0, 1.5)), (0, 0, 2.0)),
                   plate=(box_hex((2, 2, 1), (4.0, 4.0, 1.0)), (-0.5, -0.5, 3.55)),
                   side=(box_hex((2, 2, 2), (1.0, 1.0, 1.0)), (5.0, 0.0, 0.0)))
    mat = NeoHookean(10.0, 0.45, 1e-9)
    n_side = mesh.blocks["side"].n_elements
    return Model.from_mesh(
        mesh, {"bottom": StVenantKirchhoff(20.0, 0.3, 1e-9), "top": mat, "plate": mat,
               "side": TransverselyIsotropic(density=1e-9)},
        fibres={"side": np.tile([0.0, 0.6, 0.8], (n_side, 1))}, formulations={"side": "h8r"},
        fixed=[FixedDofs("bottom_zmin"), FixedDofs("side_xmin")],
        ties=[Tie("glue", slave="top_zmin", master="bottom_zmax")],
        bodies=[RigidBody("plate", part="plate", fixed_dofs=(0, 1, 2, 3, 4, 5))],
        contacts=[ContactPair("press", slave="top_zmax", master="plate_zmin", two_pass=True)],
        springs=[Springs("spring", nodes_a=mesh.node_sets["bottom_xmax"], stiffness=2.0, rest_length=0.0)])


def _solve(monkeypatch, mode):
    monkeypatch.setattr(launch, "LOOPS", mode)
    model = _model()
    ctrl = model.control().prescribe_body("plate", 2, -0.1).add_total_force("side_xmax", np.array([0.5, 0.2, 0.0]))
    return Solver(model).solve_step(LoadStep("press", ctrl, ramp_steps=100, tol_force=1e-4, tol_disp=1e-4,
                                             max_steps=3000))


@pytest.mark.slow
def test_serial_and_parallel_loops_agree_and_each_repeats_bitwise(monkeypatch):
    """Serial and parallel variants of every kernel solve the same problem to rounding; not always
    bitwise, since Taichi compiles with fast math and LLVM may order a variant's operations
    differently (the H8R transversely isotropic kernel differs by 4e-16 of its forces). Tolerance
    1e-10 of the largest displacement: such rounding differences, carried through a relaxation to
    a 1e-4 residual, stay near 1e-13 (the 1 mm knee: at most 2e-13 mm). Each variant repeats bitwise."""
    s, p, again = (_solve(monkeypatch, m) for m in ("serial", "parallel", "serial"))
    assert s.n_steps == p.n_steps
    scale = np.abs(s.u).max()
    assert scale > 0.01  # the plate pressed the block
    assert np.abs(s.u - p.u).max() <= 1e-10 * scale
    assert np.abs(s.spring_force - p.spring_force).max() <= 1e-10 * np.abs(s.spring_force).max()
    assert np.array_equal(s.u, again.u)
    assert np.array_equal(s.contact["press"]["pressure"], again.contact["press"]["pressure"])


def test_prepared_launch_gives_taichis_results_bitwise(monkeypatch):
    """Every per-increment kernel launched through prepared contexts and through Taichi's own
    path: the same relaxation, bitwise."""
    monkeypatch.setattr(launch, "LOOPS", "auto")
    runs = []
    for mode in ("taichi", "prepared"):
        monkeypatch.setattr(launch, "LAUNCH", mode)
        runs.append(_solve(monkeypatch, "auto"))
    a, b = runs
    assert a.n_steps == b.n_steps and np.abs(a.u).max() > 0.01
    assert np.array_equal(a.u, b.u)
    assert np.array_equal(a.spring_force, b.spring_force)
    assert np.array_equal(a.contact["press"]["pressure"], b.contact["press"]["pressure"])


def test_prepared_launch_follows_its_arguments():
    """New scalars every call, arrays replaced (a context is never reused for an array that is
    gone, whatever id a new one takes), template variants, and a kernel that returns a value
    (Taichi's path)."""
    import taichi as ti

    @launch.kernel
    def axpy(y: ti.types.ndarray(ndim=1), x: ti.types.ndarray(ndim=1), a: float, k: ti.i32, serial: ti.template()):
        ti.loop_config(serialize=serial)
        for i in range(y.shape[0]):
            y[i] += a * x[i] + k

    @launch.kernel
    def total(x: ti.types.ndarray(ndim=1)) -> float:
        s = 0.0
        for i in range(x.shape[0]):
            s += x[i]
        return s

    rng = np.random.default_rng(3)
    for n in (5, 7, 5, 300, 5):  # arrays made and dropped: ids come back
        xs = rng.standard_normal(n)
        x, y = ti.ndarray(float, n), ti.ndarray(float, n)
        x.from_numpy(xs)
        y.fill(1.0)
        expect = np.ones(n)
        for a, k, serial in ((0.5, 2, True), (-1.25, 0, False), (3.0, -1, True)):
            axpy(y, x, a, k, serial)
            expect = expect + a * xs + k
        assert np.allclose(y.to_numpy(), expect, rtol=0, atol=1e-12)
        assert total(x) == pytest.approx(xs.sum())
    assert len(axpy.prepared.entries) <= launch._CACHED_CONTEXTS
    assert not total.prepared.ok  # a returned value: Taichi's own launch


def test_taichi_source_positions_are_unwrapped_and_an_error_still_names_its_line():
    """The tests' fixture, like ``init_taichi``, keeps Taichi's source positions unwrapped; a kernel
    that cannot compile still fails with its file, line and source text in the message."""
    import inspect

    import taichi as ti
    from taichi.lang.ast import ast_transformer_utils as atu
    from taichi.lang.exception import TaichiCompilationError

    from tiknee.runtime import _Unwrapped

    assert atu.TextWrapper is _Unwrapped

    @ti.kernel
    def broken(x: ti.types.ndarray()):
        for i in range(x.shape[0]):
            x[i] = a_name_no_scope_defines + 1.0  # noqa: F821

    line = inspect.getsourcelines(broken.__wrapped__)[1] + 3  # the undefined name's line
    with pytest.raises(TaichiCompilationError) as err:
        broken(np.zeros(3))
    msg = str(err.value)
    assert f'File "{__file__}", line {line}, in broken:' in msg, msg
    assert "x[i] = a_name_no_scope_defines + 1.0" in msg and "^^^^" in msg, msg
