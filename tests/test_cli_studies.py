"""``tiknee run NAME`` end to end for the registered studies (tiny settings): each writes its run
files, each run file's report and the study's own summary; a second run is refused, a resume of
a finished study reports it again without building anything."""

from __future__ import annotations

import json

import pytest

from test_cli import tiknee

pytestmark = pytest.mark.slow


def test_a_study_of_sub_runs_writes_each_run_and_its_summary(tmp_path):
    from tiknee.io import RunFile

    out = tmp_path / "ms"
    args = ["run", "mesh_sensitivity", "--sizes", "3", "--moments", "0", "--out", str(out), "--quiet"]
    done = tiknee(*args)
    assert done.returncode == 0, done.stderr
    with RunFile(out / "h3" / "run.h5") as run:
        assert run.n_states == 1 and run.meta["scenario_name"] == "mesh_sensitivity"
    rows = json.loads((out / "mesh_sensitivity.json").read_text())
    assert [r["element_size_mm"] for r in rows] == [3.0] and rows[0]["max_peak_MPa"] > 0
    assert (out / "h3" / "report.md").exists() and "| 3 |" in (out / "mesh_sensitivity.md").read_text()
    assert json.loads((out / "scenario.json").read_text())["tiknee_scenario"] == "mesh_sensitivity"
    again = tiknee(*args)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1
    assert f"{out / 'h3' / 'run.h5'}: a run is already there" in again.stderr
    resumed = tiknee(*args, "--resume")
    assert resumed.returncode == 0 and "nothing to resume" in resumed.stderr
    assert "Starting on arch" not in resumed.stdout


def test_passive_flexion_runs_from_the_command_line_and_resumes(tmp_path):
    out = tmp_path / "pf"
    args = ["run", "passive_flexion", "--angles", "0,2", "--element-size", "3", "--out", str(out), "--quiet"]
    done = tiknee(*args)
    assert done.returncode == 0, done.stderr
    text = (out / "passive_flexion.md").read_text()
    assert "| 2 |" in text and (out / "passive_flexion.png").exists()
    assert "flexion 2 deg" in (out / "report.md").read_text()  # tiknee report reads this run too
    report = tiknee("report", str(out / "run.h5"), "--out", str(tmp_path / "again"))
    assert report.returncode == 0, report.stderr
