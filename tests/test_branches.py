"""A run's branches side by side (:mod:`tiknee.branches`): the chains of a state tree, the same
run file as the serial loop bit for bit (the second chain solved in the worker), a resume of a
run stopped mid-way, a failure in either process recorded at its state with the states before
it written, a worker that cannot start and one that dies (their states solved here).

The worker processes import this module to build their model (``_setup``), as a scenario's
worker imports its scenario module."""

from __future__ import annotations

import os

import numpy as np
import pytest

from helpers import indentation_model, process_alive
from tiknee.branches import chains, run_states_side_by_side
from tiknee.io import RunFile, RunWriter
from tiknee.materials import NeoHookean
from tiknee.post.runs import state_differences
from tiknee.runner import StateSpec, open_run, run_states, state_datasets
from tiknee.solver import LoadStep, NotConvergedError, Solver

MAT = NeoHookean(E=10.0, nu=0.3, density=1e-9)
LOADS = (4.0, 6.0, 8.0, 3.0, 2.0)  # N on the indenter: 0 -> 1 -> 2, and 0 -> 3 -> 4
PARENTS = (-1, 0, 1, 0, 3)


def _model():
    return indentation_model(MAT)


def _specs(model, hopeless=None):
    def step(i, f):
        if i == hopeless:  # a tolerance no relaxation reaches in its increments
            return lambda: LoadStep("hopeless", model.control().set_body_load("indenter", force=(0.0, 0.0, -f)),
                                    tol_force=1e-12, max_steps=150, ramp_steps=100, accept_force=None)
        return lambda: LoadStep(f"{f:g} N", model.control().set_body_load("indenter", force=(0.0, 0.0, -f)),
                                tol_force=1e-5, ramp_steps=100)
    return [StateSpec(f"{f:g} N", p, step(i, f), {"load_N": f}) for i, (f, p) in enumerate(zip(LOADS, PARENTS))]


def _record(i, res, solver):
    attrs, datasets = state_datasets(res)
    return {**attrs, "pid": os.getpid()}, datasets  # which process solved it


def _dying_record(i, res, solver):
    if i == 4:
        os._exit(3)  # the worker process ends at once, as a killed one does
    return _record(i, res, solver)


def _setup(kind="plain", hopeless=None):
    """A worker's (solver, specs, record); ``kind`` 'broken': it cannot start; 'dying': it ends
    while recording state 4."""
    if kind == "broken":
        raise RuntimeError("this worker cannot start")
    model = _model()
    return Solver(model), _specs(model, hopeless), _dying_record if kind == "dying" else _record


def _run(path, jobs=2, stop_after=None, resume=False, setup_args=(), hopeless=None):
    model = _model()
    writer = (RunWriter.resume(path, {"loads": list(LOADS)}) if resume else
              open_run(path, model, scenario_name="indent", scenario={"loads": list(LOADS)},
                       planned_states=len(LOADS)))
    with writer:
        return run_states_side_by_side(Solver(model), writer, _specs(model, hopeless), _record, jobs=jobs,
                                       setup=_setup, setup_args=setup_args or ("plain", hopeless),
                                       stop_after=stop_after)


def _serial(path):
    model = _model()
    with open_run(path, model, scenario_name="indent", scenario={"loads": list(LOADS)},
                  planned_states=len(LOADS)) as w:
        return run_states(Solver(model), w, _specs(model), _record)


def _same_files(a_path, b_path, n):
    """The two run files' states the same, restart arrays included; returns the pids of ``b``'s."""
    with RunFile(a_path) as a, RunFile(b_path) as b:
        assert a.n_states == b.n_states == n
        for i in range(n):
            sa, sb = a.state(i, restart=True), b.state(i, restart=True)
            assert sa["parent"] == PARENTS[i] and sa["load_N"] == LOADS[i]
            diffs, only, items = state_differences(sa, sb, ignore=("pid", "wall_s"))
            assert not diffs and not only and items > 0, f"state {i}: {diffs} {only}"
        return [b.state(i)["pid"] for i in range(n)]


def test_chains_of_a_state_tree():
    def specs(parents):
        return [StateSpec(str(i), p, lambda: None) for i, p in enumerate(parents)]

    sweep = [-1] + list(range(15)) + [0] + list(range(16, 30))  # the knee sweep's 31 states
    assert chains(specs(sweep), 0) == [list(range(16)), list(range(16, 31))]
    assert chains(specs(sweep), 5) == [list(range(5, 16)), list(range(16, 31))]  # resumed inside the varus chain
    assert chains(specs(sweep), 16) == [list(range(16, 31))]
    assert chains(specs([-1, 0, 0, 2, 1, 4]), 0) == [[0, 1], [2, 3], [4, 5]]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    path = tmp_path_factory.mktemp("serial") / "serial.h5"
    assert _serial(path) == len(LOADS)
    return path


def test_side_by_side_writes_the_serial_run_bit_for_bit(tmp_path, serial):
    path = tmp_path / "side.h5"
    assert _run(path) == len(LOADS)
    pids = _same_files(serial, path, len(LOADS))
    assert pids[:3] == [os.getpid()] * 3 and pids[3] == pids[4] != os.getpid()  # the second chain in the worker
    with RunFile(path) as r:  # a finished run keeps no restart arrays, as the serial loop's
        assert all("restart" not in r.state(i, restart=True) for i in range(len(LOADS)))


@pytest.mark.parametrize("stop, kept", [(2, (0, 1)), (4, (3,))],
                         ids=["stopped in the first chain", "stopped in the second"])
def test_a_side_by_side_run_stopped_and_resumed_is_the_serial_run(tmp_path, serial, stop, kept):
    path = tmp_path / "part.h5"
    assert _run(path, stop_after=stop) == stop
    with RunFile(path) as r:  # the restart arrays of the states a resume starts from, and only those
        assert r.n_states == stop
        assert [i for i in range(stop) if "restart" in r.state(i, restart=True)] == list(kept)
    assert _run(path, resume=True) == len(LOADS) - stop
    _same_files(serial, path, len(LOADS))


@pytest.mark.parametrize("hopeless", [1, 3], ids=["in this process's chain", "in the worker's chain"])
def test_a_failure_is_recorded_at_its_state_with_the_states_before_it(tmp_path, serial, hopeless):
    path = tmp_path / "run.h5"
    with pytest.raises(NotConvergedError):
        _run(path, hopeless=hopeless)
    with RunFile(path) as r, RunFile(serial) as s:
        assert r.n_states == hopeless and r.failure["state"] == hopeless
        assert r.failure["error"] == "NotConvergedError"
        for i in range(hopeless):
            assert np.array_equal(r.state(i)["u"], s.state(i)["u"])


def test_a_worker_that_cannot_start_leaves_its_chain_to_this_process(tmp_path, serial):
    path = tmp_path / "run.h5"
    assert _run(path, setup_args=("broken",)) == len(LOADS)
    assert _same_files(serial, path, len(LOADS)) == [os.getpid()] * len(LOADS)


def test_a_worker_that_dies_leaves_its_lost_states_to_this_process(tmp_path, serial):
    """The worker ends while it records state 4, after reporting state 3: state 4 is solved
    here from state 3's snapshot."""
    path = tmp_path / "run.h5"
    assert _run(path, setup_args=("dying",)) == len(LOADS)
    pids = _same_files(serial, path, len(LOADS))
    assert pids[3] != os.getpid() and pids[4] == os.getpid()


def test_a_worker_whose_parent_died_while_it_started_ends(tmp_path):
    """A worker's parent killed before the worker asked to end with it (the kernel then sends no
    signal): the worker ends at once instead of waiting on a job its parent left half-sent (a
    kill -9 of ``tiknee run --jobs 2`` at that moment had left one for good, holding the run's
    output pipes)."""
    import subprocess
    import sys
    import time

    script = (
        "import multiprocessing, sys, time\n"
        "def child(started):\n"
        "    started.set()\n"
        "    time.sleep(1.5)  # the parent is gone by now\n"
        "    from tiknee.branches import _end_with_the_parent\n"
        "    _end_with_the_parent()\n"
        "    time.sleep(600)\n"
        "if __name__ == '__main__':\n"
        "    ctx = multiprocessing.get_context('spawn')\n"
        "    started = ctx.Event()\n"
        "    p = ctx.Process(target=child, args=(started,))\n"
        "    p.start()\n"
        "    assert started.wait(60)\n"
        "    print(p.pid, flush=True)\n"
        "    import os; os._exit(0)\n")
    main = tmp_path / "parent.py"  # a file: a spawned child imports its parent's main module
    main.write_text(script)
    out = tmp_path / "out.txt"  # a file, not a pipe: a worker left behind would hold a pipe open
    with open(out, "w") as fh:
        subprocess.run([sys.executable, str(main)], stdout=fh, stderr=subprocess.DEVNULL, timeout=60)
    pid = int(out.read_text().split()[-1])
    deadline = time.time() + 20.0
    while time.time() < deadline and process_alive(pid):
        time.sleep(0.2)
    alive = process_alive(pid)
    if alive:
        os.kill(pid, 9)
    assert not alive

