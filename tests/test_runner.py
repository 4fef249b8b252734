"""The generic runner on a model of the user's own (no knee): a run file without knee data,
branches from a parent state, a resume equal to the uninterrupted run bit for bit, the restart
arrays kept only where a resume can start, and a failure recorded with the states before it."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import indentation_model
from tiknee.io import RunFile, RunWriter
from tiknee.materials import NeoHookean
from tiknee.runner import StateSpec, check_parents, open_run, run_states, state_datasets
from tiknee.solver import LoadStep, Solver

MAT = NeoHookean(E=10.0, nu=0.3, density=1e-9)
LOADS = (4.0, 8.0, 2.0)  # N on the indenter; the third state branches from the first
PARENTS = (-1, 0, 0)


def _model():
    return indentation_model(MAT)


def _specs(model):
    def step(f):
        return lambda: LoadStep(f"{f:g} N", model.control().set_body_load("indenter", force=(0.0, 0.0, -f)),
                                tol_force=1e-5, ramp_steps=100)
    return [StateSpec(f"{f:g} N", p, step(f), {"load_N": f}) for f, p in zip(LOADS, PARENTS)]


def _record(i, res, solver):
    return state_datasets(res)


def _run(model, path, stop_after=None, resume=False):
    writer = (RunWriter.resume(path, {"loads": list(LOADS)}) if resume else
              open_run(path, model, scenario_name="indent", scenario={"loads": list(LOADS)}, planned_states=3))
    with writer:
        return run_states(Solver(model), writer, _specs(model), _record, stop_after=stop_after)


@pytest.mark.parametrize("stop", [1, 2], ids=["resumed inside the chain", "resumed at the branch"])
def test_an_own_model_runs_branches_and_resumes_bit_for_bit(tmp_path, stop):
    """Stopped after state 0, the resumed state 1 starts from state 0 read back from the file while
    the uninterrupted run continues in memory; stopped after state 1, state 2 branches back to 0."""
    model = _model()
    full, part = tmp_path / "full.h5", tmp_path / "part.h5"
    assert _run(model, full) == 3
    assert _run(model, part, stop_after=stop) == stop
    assert _run(model, part, resume=True) == 3 - stop
    with RunFile(full) as a, RunFile(part) as b:
        assert a.n_states == b.n_states == 3 and a.planned_states == 3
        assert "knee_centre" not in a.model_attrs and a.ligament_names == []
        for i in range(3):
            sa, sb = a.state(i), b.state(i)
            assert sa["parent"] == PARENTS[i] and sa["load_N"] == LOADS[i]
            assert np.array_equal(sa["u"], sb["u"]) and np.array_equal(sa["contact"]["press"]["fn"],
                                                                      sb["contact"]["press"]["fn"])
            # the contact carries the load (to the force tolerance)
            assert sa["contact"]["press"]["fn"].sum() == pytest.approx(LOADS[i], rel=1e-3)
    with RunFile(full) as a:  # a finished run keeps no restart arrays
        assert all("restart" not in a.state(i, restart=True) for i in range(3))


def test_restarts_are_kept_while_a_later_state_starts_from_them(tmp_path):
    model = _model()
    path = tmp_path / "run.h5"
    _run(model, path, stop_after=2)
    with RunFile(path) as r:
        assert "restart" in r.state(0, restart=True) and "restart" not in r.state(1, restart=True)


def test_a_failing_state_is_recorded_and_the_states_before_it_stay(tmp_path):
    from tiknee.solver import NotConvergedError

    model = _model()
    path = tmp_path / "run.h5"
    specs = _specs(model)
    specs[1] = StateSpec("hopeless", 0, lambda: LoadStep("hopeless", model.control().set_body_load(
        "indenter", force=(0.0, 0.0, -8.0)), tol_force=1e-12, max_steps=150, ramp_steps=100, accept_force=None))
    with open_run(path, model, scenario_name="indent", scenario={}, planned_states=3) as w:
        with pytest.raises(NotConvergedError):
            run_states(Solver(model), w, specs, _record)
    with RunFile(path) as r:
        assert r.n_states == 1 and r.failure["state"] == 1 and r.failure["error"] == "NotConvergedError"


def test_a_state_must_start_from_an_earlier_one():
    with pytest.raises(ValueError, match=r"state 1 \(b\): parent 1, expected -1 or an earlier state"):
        check_parents([StateSpec("a", -1, lambda: None), StateSpec("b", 1, lambda: None)])


def test_tiknee_report_reads_a_run_of_an_own_model(tmp_path):
    """The report of a run without knee data: its states and each contact pass' totals."""
    from tiknee.cli import main

    model = _model()
    _run(model, tmp_path / "run.h5", stop_after=2)
    assert main(["report", str(tmp_path / "run.h5")]) == 0
    text = (tmp_path / "report.md").read_text()
    assert "Incomplete run: 2 of 3 planned states" in text
    assert "| press force N |" in text and "| 1 | 8 N |" in text
