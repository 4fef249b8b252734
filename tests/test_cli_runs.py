"""``tiknee run`` end to end on a coarse knee: a failing state keeps and reports the states
before it, ``--overwrite`` replaces a run, kill -9 at random moments loses nothing and the
resumed run equals the uninterrupted one bit for bit, and a full disk fails with one line."""

from __future__ import annotations

import pytest

from test_cli import tiknee

import crash_harness

pytestmark = pytest.mark.slow


def test_a_diverging_state_ends_the_run_with_the_states_before_it_reported(tmp_path):
    from tiknee.io import RunFile

    out = tmp_path / "run"
    proc = tiknee("run", "mootanah2014", "--element-size", "3", "--moments", "0,1000", "--out", str(out), "--quiet")
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "DivergenceError" in lines[0] and "+1000 Nm" in lines[0]
    assert "1 state before it kept and reported" in lines[0]
    with RunFile(out / "run.h5") as run:
        assert run.n_states == 1 and run.planned_states == 2 and run.failure["state"] == 1
    report = (out / "report.md").read_text()
    assert "Incomplete run: 1 of 2 planned states" in report and "The run failed at state 1 (+1000 Nm)" in report
    assert "states: 1, every one converged" in proc.stdout  # the summary

    again = tiknee("run", "mootanah2014", "--element-size", "3", "--moments", "0,1000", "--out", str(out))
    assert again.returncode == 2 and "a run is already there" in again.stderr  # never replaced silently
    made = tiknee("scenario", "mootanah2014", "--element-size", "3", "--moments", "0,3", "--out",
                  str(tmp_path / "s.json"))
    assert made.returncode == 0, made.stderr
    done = tiknee("run", "--scenario-file", str(tmp_path / "s.json"), "--out", str(out), "--quiet", "--overwrite")
    assert done.returncode == 0, done.stderr
    assert "X server" not in done.stderr and "coincident" not in done.stderr  # quiet: VTK and the mesh check
    assert (out / "scenario.json").read_text() == (tmp_path / "s.json").read_text()  # the run's own copy
    with RunFile(out / "run.h5") as run:
        assert run.n_states == 2 and run.failure is None
        assert list(run.moments) == [0.0, 3.0]
    assert "Incomplete" not in (out / "report.md").read_text()
    assert "FSE vs cadaver" in done.stdout and "lift-off" in done.stdout and "Medial share" in done.stdout


def test_kill_9_at_random_moments_loses_no_state_and_resumes_bit_for_bit(tmp_path):
    """Three kills (the script ``scenarios/crash_harness.py`` makes 20): at a random moment, during
    a state's write, at a random moment; then a resume to the end equals the uninterrupted run."""
    record = crash_harness.harness(tmp_path / "harness", kills=3, seed=11, moments="0,3,-3")
    for row in record["kills"]:
        assert row["opens"] and row["lost_states"] == 0 and not row["differences"], row
    assert record["final"]["exit"] == 0 and record["final"]["states"] == 3
    assert record["final"]["differences"] == []
    assert record["ok"]


def test_a_full_disk_fails_with_one_line_and_keeps_the_finished_states(tmp_path):
    """A 3.5 MB file system holds the 3 mm knee's run file with its first state, not the second."""
    result = crash_harness.full_disk(tmp_path, size_kib=3500, moments="0,3,-3")
    if "skipped" in result:
        pytest.skip(result["skipped"])
    assert result["exit"] == 1
    assert len(result["stderr"]) == 1 and "No space left on device" in result["stderr"][0], result
    assert result["states_kept"] >= 1 and "state before it kept" in result["stderr"][0]
    assert not result["part_left"]


def test_ctrl_c_keeps_the_finished_states_and_resume_finishes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from test_cli import ROOT
    from tiknee.io import RunFile, RunFileError

    out = tmp_path / "run"
    # six states: after the first is written, the other five take far longer than the 0.2 s poll
    args = ["run", "mootanah2014", "--element-size", "3", "--moments", "0,3,6,9,-3,-6", "--out", str(out), "--quiet"]
    # Ctrl-C as a terminal delivers it: the child's SIGINT at its default and unblocked, whatever
    # the test process holds (Python keeps a SIGINT that was ignored at its start ignored, and a
    # signal mask survives exec)
    def terminal_sigint():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    proc = subprocess.Popen([sys.executable, "-m", "tiknee.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=terminal_sigint)
    deadline, seen = time.time() + 300, None
    while time.time() < deadline and proc.poll() is None:  # wait for the first state in the file
        try:
            with RunFile(out / "run.h5") as run:
                if run.n_states >= 1:
                    seen = run.n_states
                    break
        except RunFileError:
            pass
        time.sleep(0.2)
    alive = proc.poll() is None
    if alive:
        os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, f"exit {proc.returncode}; states seen before the signal {seen}, alive {alive}; {err}"
    assert "interrupted" in err and "--resume" in err and "Traceback" not in err
    with RunFile(out / "run.h5") as run:
        kept = run.n_states
    assert 1 <= kept < 6
    done = tiknee(*args, "--resume")
    assert done.returncode == 0, done.stderr
    with RunFile(out / "run.h5") as run:
        assert run.n_states == 6
    again = tiknee(*args, "--resume")  # nothing left: reported again, no model built
    assert again.returncode == 0 and "nothing to resume" in again.stderr
    assert "Starting on arch" not in again.stdout and "states: 6" in again.stdout


def test_a_single_precision_run_converges_near_the_double_one(tmp_path):
    """``--precision f32`` on the coarse knee: every state converges to the same tolerance, and
    the compartment forces lie within 3 N of float64's. (The rigid bodies' rotations are
    orthonormal to 1e-7 in float32; the host takes the nearest rotation before the kinematics'
    1e-8 check, which once failed the run.) 3 N: float64's own moves between two valid
    relaxation paths at this tolerance (docs/benchmarks.md)."""
    import numpy as np

    from tiknee.io import RunFile
    from tiknee.post.compartments import compartment_curves

    curves = {}
    for p in ("f64", "f32"):
        out = tmp_path / p
        proc = tiknee("run", "mootanah2014", "--element-size", "3", "--moments", "0,4,-4", "--precision", p,
                      "--out", str(out), "--quiet")
        assert proc.returncode == 0, proc.stderr
        assert "states: 3, every one converged" in proc.stdout
        with RunFile(out / "run.h5") as run:
            curves[p] = compartment_curves(run)
    for k in ("medial_force", "lateral_force"):
        assert np.abs(getattr(curves["f32"], k) - getattr(curves["f64"], k)).max() < 3.0
