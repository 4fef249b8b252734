"""The command line refuses every mistake with one line: exit status, the culprit named, no
traceback, nothing built (Taichi never starts), nothing written or overwritten.

Each case runs ``tiknee`` in a fresh process, as a user would. The run files the ``--resume``
cases need are written directly (a two-hexahedron mesh and the scenario settings the run would
store), so no knee is built or solved here; runs that solve are in ``test_cli_runs.py``.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiknee.io import RunWriter
from tiknee.knee.scenario import SweepScenario

ROOT = Path(__file__).resolve().parents[1]
STORED = SweepScenario(element_size=2.5, moments_nm=(0.0, 4.0, -4.0))
"""The scenario of the stored run the ``--resume`` cases meet."""

BASE = ["run", "mootanah2014", "--element-size", "2.5", "--moments", "0,4,-4"]
"""The options that match :data:`STORED`."""


def write_run(path: Path, scenario: SweepScenario = STORED, n_states: int = 1, precision: str = "f64") -> Path:
    """A run file holding ``n_states`` states of ``scenario`` (placeholder mesh and values)."""
    x, y, z = np.meshgrid([0.0, 1.0], [0.0, 1.0], [0.0, 1.0], indexing="ij")
    nodes = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    cells = np.array([[0, 4, 6, 2, 1, 5, 7, 3]])
    top = np.array([[1, 5, 7, 3]])
    path.parent.mkdir(parents=True, exist_ok=True)
    with RunWriter.create(
        path, mesh_nodes=nodes, parts={"tibial_cartilage": ("hexahedron", cells)}, surfaces={"top": top},
        model_attrs={"knee_centre": [0.5, 0.5, 0.5], "medial_axis": [1.0, 0.0, 0.0],
                     "anterior_axis": [0.0, 1.0, 0.0], "proximal_axis": [0.0, 0.0, 1.0]},
        scenario_name=scenario.name, scenario=scenario.as_dict(),
        metadata={"backend": "cpu", "arch": "x64", "precision": precision},
        planned_states=len(scenario.moments_nm),
    ) as w:
        for i in range(n_states):
            attrs = {"name": f"{scenario.moments_nm[i]:+g} Nm", "moment_Nm": scenario.moments_nm[i], "axial_N": 374.0,
                     "n_steps": 10, "time": 0.1, "residual": 1e-3, "disp_change": 1e-4, "kinetic_energy": 0.0,
                     "internal_energy": 1.0, "ke_ie_ratio": 0.0, "wall_s": 0.1, "dt": 1e-6}
            w.write_state(i, attrs, {"u": np.full((8, 3), 0.01 * i)})
    return path


def tiknee(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "ENABLE_TAICHI_HEADER_PRINT"}
    return subprocess.run([sys.executable, "-m", "tiknee.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd, env=env)


def digest(folder: Path) -> dict[str, str]:
    """What is in a folder: relative path -> sha256 of the bytes."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _setup(kind: str, tmp: Path) -> Path:
    """Prepare what a case meets on disk; returns the --out folder or the file to report."""
    out = tmp / "out"
    if kind == "run there":
        write_run(out / "run.h5")
    elif kind == "f32 run there":
        write_run(out / "run.h5", precision="f32")
    elif kind == "file":
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("not a folder\n")
    elif kind == "empty dir":
        out.mkdir(parents=True)
    elif kind == "empty file":
        out = tmp / "empty.h5"
        out.write_bytes(b"")
    elif kind == "random bytes":
        out = tmp / "random.h5"
        out.write_bytes(np.random.default_rng(7).bytes(4096))
    elif kind.startswith("truncated"):
        full = write_run(tmp / "full" / "run.h5", n_states=3)
        data = full.read_bytes()
        fraction = {"truncated half": 0.5, "truncated end": 0.97, "truncated head": 0.05}[kind]
        out = tmp / "cut.h5"
        out.write_bytes(data[: int(len(data) * fraction)])
    elif kind == "hdf5 not a run":
        import h5py

        out = tmp / "other.h5"
        with h5py.File(out, "w") as f:
            f["x"] = np.arange(3)
    elif kind == "scenario file, unknown field":
        out = tmp / "s.json"
        out.write_text('{"tiknee_scenario": "mootanah2014", "settings": {"element_sise": 2}}')
    elif kind == "scenario file, bad value":
        out = tmp / "s.json"
        out.write_text('{"tiknee_scenario": "mootanah2014", "settings": {"model": {"tibia_density": -1}}}')
    elif kind.startswith("scenario text:"):
        out = tmp / "s.json"
        out.write_text(kind.split(":", 1)[1])
    elif kind == "run with a stray group":
        import h5py

        write_run(out / "run.h5")
        with h5py.File(out / "run.h5", "r+") as f:
            f.create_group("states/abc")
    elif kind == "run with a gap":
        import h5py

        write_run(out / "run.h5", n_states=3)
        with h5py.File(out / "run.h5", "r+") as f:
            del f["states/0001"]
    elif kind == "folder to report":
        out = tmp / "adir"
        out.mkdir()
    return out


# (case id, what is on disk, arguments with {out}, expected exit status, text the line must contain)
CASES = [
    ("element size 0", None, BASE + ["--out", "{out}", "--element-size", "0"], 2, "--element-size 0"),
    ("element size -1", None, BASE + ["--out", "{out}", "--element-size", "-1"], 2, "--element-size -1"),
    ("element size nan", None, BASE + ["--out", "{out}", "--element-size", "nan"], 2, "--element-size nan"),
    ("element size text", None, BASE + ["--out", "{out}", "--element-size", "fine"], 2, "--element-size"),
    ("moments not numbers", None, BASE + ["--out", "{out}", "--moments", "a,b"], 2, "'a' is not a number"),
    ("moments empty", None, BASE + ["--out", "{out}", "--moments="], 2, "--moments"),
    ("moments out of order", None, BASE + ["--out", "{out}", "--moments", "0,5,3"], 2, "--moments 0,5,3"),
    ("moments without 0", None, BASE + ["--out", "{out}", "--moments", "5,6"], 2, "first state must be 0"),
    ("moments infinite", None, BASE + ["--out", "{out}", "--moments", "0,inf"], 2, "finite"),
    ("moments twice", None, BASE + ["--out", "{out}", "--moments", "0,5,5"], 2, "--moments 0,5,5"),
    ("tolerance negative", None, BASE + ["--out", "{out}", "--tol-force", "-1"], 2, "--tol-force -1"),
    ("tolerance zero", None, BASE + ["--out", "{out}", "--tol-force", "0"], 2, "--tol-force 0"),
    ("damping unknown", None, BASE + ["--out", "{out}", "--damping", "viscous"], 2, "--damping"),
    ("precision unknown", None, BASE + ["--out", "{out}", "--precision", "f16"], 2, "--precision"),
    ("backend unknown", None, BASE + ["--out", "{out}", "--backend", "metal"], 2, "--backend"),
    ("scenario unknown", None, ["run", "gait", "--out", "{out}"], 2, "gait"),
    ("resume and overwrite", None, BASE + ["--out", "{out}", "--resume", "--overwrite"], 2, "--overwrite"),
    ("out is a file", "file", BASE + ["--out", "{out}"], 2, "is a file"),
    ("out below a file", "file", BASE + ["--out", "{out}/sub"], 2, "is a file"),
    ("run already there", "run there", BASE + ["--out", "{out}"], 2, "a run is already there"),
    ("resume, nothing there", None, BASE + ["--out", "{out}", "--resume"], 2, "nothing to resume"),
    ("resume, empty folder", "empty dir", BASE + ["--out", "{out}", "--resume"], 2, "nothing to resume"),
    ("resume, other element size", "run there",
     ["run", "mootanah2014", "--element-size", "2", "--moments", "0,4,-4", "--out", "{out}", "--resume"], 2,
     "element_size: file 2.5, given 2.0"),
    ("resume, other moments", "run there",
     ["run", "mootanah2014", "--element-size", "2.5", "--moments", "0,5,-5", "--out", "{out}", "--resume"], 2,
     "moments_nm"),
    ("resume, other precision", "run there", BASE + ["--out", "{out}", "--resume", "--precision", "f32"], 2,
     "precision"),
    ("resume, other precision (f32 run)", "f32 run there", BASE + ["--out", "{out}", "--resume"], 2, "precision"),
    ("resume, untuned ligaments", "run there", BASE + ["--out", "{out}", "--resume", "--untuned-ligaments"], 2,
     "tuned_ligaments"),
    ("scenario file missing", None, ["run", "--scenario-file", "{out}.json", "--out", "{out}"], 2,
     "out.json: cannot be read"),
    ("scenario file, unknown field", "scenario file, unknown field",
     ["run", "--scenario-file", "{out}", "--out", "{out}_run"], 2, "unknown field 'element_sise'"),
    ("scenario file, bad value", "scenario file, bad value",
     ["run", "--scenario-file", "{out}", "--out", "{out}_run"], 2, "KneeModelSettings.tibia_density = -1.0"),
    ("scenario file, bad option over it", "scenario file, unknown field",
     ["run", "--scenario-file", "{out}", "--element-size", "0", "--out", "{out}_run"], 2, "element_sise"),
    ("scenario file, ramp 0", 'scenario text:{"tiknee_scenario": "mootanah2014", "settings": {"ramp_steps": 0}}',
     ["run", "--scenario-file", "{out}", "--out", "{out}_run"], 2, "SweepScenario.ramp_steps = 0"),
    ("scenario file, name a list", 'scenario text:{"tiknee_scenario": ["mootanah2014"]}',
     ["run", "--scenario-file", "{out}", "--out", "{out}_run"], 2, "tiknee_scenario = ['mootanah2014']"),
    ("scenario file, huge number", 'scenario text:{"tiknee_scenario": "mootanah2014", "settings": {"element_size": 1'
     + "0" * 400 + "}}", ["run", "--scenario-file", "{out}", "--out", "{out}_run"], 2, "expected a finite number"),
    ("scenario file, a ligament missing", 'scenario text:{"tiknee_scenario": "mootanah2014", "settings": {"model": '
     '{"materials": {"ligament_moduli": {"MCL": {"-15": 60, "0": 43, "15": 10}}}}}}',
     ["run", "--scenario-file", "{out}", "--out", "{out}_run"], 2, "lacks ligaments ['acl', 'lcl', 'mcl', 'pcl']"),
    ("scenario file, negative contact gain", 'scenario text:{"tiknee_scenario": "mootanah2014", "settings": {"model": '
     '{"contact_penalty": -1}}}', ["run", "--scenario-file", "{out}", "--out", "{out}_run"], 2,
     "KneeModelSettings.contact_penalty = -1.0"),
    ("resume, a stray group in the run", "run with a stray group", BASE + ["--out", "{out}", "--resume"], 2,
     "/states/abc is not a state group"),
    ("resume, a gap in the states", "run with a gap", BASE + ["--out", "{out}", "--resume"], 2,
     "complete states [0, 2] are not 0..1"),
    ("report, missing file", None, ["report", "{out}/run.h5"], 2, "no such run file"),
    ("report, a folder", "folder to report", ["report", "{out}"], 2, "is a folder"),
    ("report, empty file", "empty file", ["report", "{out}"], 2, "an empty file"),
    ("report, random bytes", "random bytes", ["report", "{out}"], 2, "not a readable HDF5 file"),
    ("report, truncated head", "truncated head", ["report", "{out}"], 2, "cut.h5"),
    ("report, truncated half", "truncated half", ["report", "{out}"], 2, "cut.h5"),
    ("report, truncated end", "truncated end", ["report", "{out}"], 2, "cut.h5"),
    ("report, HDF5 but not a run", "hdf5 not a run", ["report", "{out}"], 2, "not a tiknee run file"),
    ("no command", None, [], 2, "command"),
    ("export, missing run", None, ["export", "{out}/run.h5", "--vtk", "{out}_v"], 2, "no such run file"),
    ("export, --vtk a file", "file", ["export", "{out}/run.h5", "--vtk", "{out}"], 2, "is a file"),
    ("export, nothing to export", None, ["export"], 2, "nothing to export"),
    ("export, --vtk without a run", None, ["export", "--vtk", "{out}"], 2, "--vtk needs a run file"),
    ("export, --febio not a .feb", None, ["export", "--febio", "{out}.txt"], 2, "ending in .feb"),
    ("export, --febio in a missing folder", None, ["export", "--febio", "{out}/x/k.feb"], 2, "an existing folder"),
    ("export, --febio bad element size", None, ["export", "--febio", "{out}.feb", "--element-size", "-1"], 2,
     "--element-size -1.0"),
    ("export, a run and --element-size", "run there", ["export", "{out}/run.h5", "--febio", "{out}.feb",
                                                      "--element-size", "2"], 2, "gives its own scenario"),
    ("export, --scenario-file and --element-size", 'scenario text:{"tiknee_scenario": "mootanah2014"}',
     ["export", "--scenario-file", "{out}", "--element-size", "2", "--febio", "{out}.feb"], 2, "give one"),
    ("export, deformable bones to FEBio", 'scenario text:{"tiknee_scenario": "mootanah2014", "settings": '
     '{"element_size": 3, "model": {"rigid_bones": false}}}', ["export", "--scenario-file", "{out}", "--febio",
                                                              "{out}.feb"], 2, "deformable-bone knee cannot be"),
    ("export, a run whose scenario builds another mesh", "run there",
     ["export", "{out}/run.h5", "--febio", "{out}.feb"], 2, "no longer builds the run's mesh"),
    ("diagnose, unknown column", 'scenario text:moment_Nm,medial_forse_exp\n0,1\n', ["diagnose", "--measured", "{out}",
     "--out", "{out}_d"], 2, "unknown column 'medial_forse_exp'"),
    ("diagnose, a moment not in the scenario", 'scenario text:moment_Nm,medial_force_exp\n0,1\n2.5,3\n',
     ["diagnose", "--measured", "{out}", "--out", "{out}_d"], 2, "moments 2.5 N m are not states"),
    ("diagnose, a bad noise model", 'scenario text:moment_Nm,medial_force_exp\n0,1\n',
     ["diagnose", "--measured", "{out}", "--noise", "force_rel=-1", "--out", "{out}_d"], 2, "--noise"),
    ("diagnose, an unknown candidate", 'scenario text:moment_Nm,medial_force_exp\n0,1\n',
     ["diagnose", "--measured", "{out}", "--candidates", "sensor,gout", "--out", "{out}_d"], 2, "no mechanism 'gout'"),
    ("diagnose, negative force", 'scenario text:moment_Nm,medial_force_exp\n0,-3\n',
     ["diagnose", "--measured", "{out}", "--out", "{out}_d"], 2, "a negative force"),
    ("diagnose, an empty curve", 'scenario text:moment_Nm,medial_force_exp,lateral_force_exp\n0,1,\n4,2,\n',
     ["diagnose", "--measured", "{out}", "--out", "{out}_d"], 2, "column lateral_force_exp is empty"),
    ("diagnose, non-numeric", 'scenario text:moment_Nm,medial_force_exp\n0,lots\n',
     ["diagnose", "--measured", "{out}", "--out", "{out}_d"], 2, "'lots' is not a number"),
    ("diagnose, bad screening moments", 'scenario text:moment_Nm,medial_force_exp\n0,1\n',
     ["diagnose", "--measured", "{out}", "--screen-moments", "0,5,x", "--out", "{out}_d"], 2, "--screen-moments"),
    ("diagnose, screening moments out of order", 'scenario text:moment_Nm,medial_force_exp\n0,1\n',
     ["diagnose", "--measured", "{out}", "--screen-moments", "5,0", "--out", "{out}_d"], 2,
     "--screen-moments = 5,0: the first state must be 0 N m"),
    ("--jobs 0", None, BASE + ["--out", "{out}", "--jobs", "0"], 2, "argument --jobs: '0': expected 'auto' or a "
     "whole number"),
    ("--jobs for a scenario of one chain", None, ["run", "passive_flexion", "--out", "{out}", "--jobs", "2"], 2,
     "--jobs 2: scenario 'passive_flexion' runs its states in one process"),
    ("diagnose, no workers", 'scenario text:moment_Nm,medial_force_exp\n0,1\n',
     ["diagnose", "--measured", "{out}", "--workers", "0", "--out", "{out}_d"], 2, "--workers 0"),
]


@pytest.mark.parametrize("case, on_disk, argv, status, culprit", CASES, ids=[c[0] for c in CASES])
def test_a_mistake_gets_one_line_and_changes_nothing(tmp_path, case, on_disk, argv, status, culprit):
    target = _setup(on_disk, tmp_path) if on_disk else tmp_path / "out"
    before = digest(tmp_path)
    proc = tiknee(*[a.replace("{out}", str(target)) for a in argv])
    assert proc.returncode == status, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert culprit in lines[0], lines[0]
    assert "Starting on arch" not in proc.stdout + proc.stderr  # Taichi never started: nothing was built
    assert digest(tmp_path) == before  # nothing written, nothing overwritten


def test_debug_shows_the_traceback(tmp_path):
    proc = tiknee("report", str(tmp_path / "missing.h5"), "--debug")
    assert proc.returncode != 0 and "Traceback" in proc.stderr and "RunFileError" in proc.stderr


def test_help_gives_every_option_a_meaning_and_a_default():
    proc = tiknee("run", "--help")
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    for option in ("--out", "--element-size", "--moments", "--tol-force", "--damping", "--bones", "--horns",
                   "--backend", "--precision"):
        start = text.index(f"{option} ", text.index("options:"))
        assert "(default:" in text[start:start + 400], option
    assert "``" not in proc.stdout and ":class:" not in proc.stdout


def test_a_complete_run_is_reported_and_an_incomplete_one_says_so(tmp_path):
    """``tiknee report`` reads a run of 1 of 3 planned states and says so at the top; after a
    recorded failure it names it."""
    from tiknee.io import RunFile, RunWriter
    from tiknee.post.report import completeness

    path = write_run(tmp_path / "run.h5", n_states=1)
    with RunFile(path) as run:
        assert run.planned_states == 3 and run.n_states == 1
        status = completeness(run)
    assert len(status) == 1 and "Incomplete run: 1 of 3 planned states" in status[0]
    with RunWriter.resume(path, STORED.as_dict()) as w:
        w.record_failure(1, "+4 Nm", "DivergenceError", "step '+4 Nm' diverged at increment 12\nmore detail")
    with RunFile(path) as run:
        assert run.failure["state"] == 1
        status = completeness(run)
    assert "it failed" in status[0]
    assert status[1] == "The run failed at state 1 (+4 Nm): DivergenceError: step '+4 Nm' diverged at increment 12"


def test_an_unwritable_out_is_refused_before_the_build(tmp_path):
    """A read-only file system (a tmpfs mounted read-only; root only): refused in one line."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)], capture_output=True).returncode:
        pytest.skip("no read-only file system can be mounted here (needs root)")
    try:
        proc = tiknee(*BASE, "--out", str(ro / "run"))
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "cannot write in" in proc.stderr and "Starting on arch" not in proc.stdout


def test_jobs_auto_counts_the_branches_a_resume_has_left(tmp_path):
    """``--jobs``: two processes on cores / 2 threads for a sweep with both branches to solve; one
    on every core once a resume has only the valgus branch left, whatever was asked."""
    import argparse

    from tiknee import registry
    from tiknee.cli import _jobs_and_threads

    cores = len(os.sched_getaffinity(0))
    entry = registry.SCENARIOS["mootanah2014"]
    sc = SweepScenario(moments_nm=(0.0, 5.0, 10.0, -5.0, -10.0))
    targets = entry.functions.run_files(sc, tmp_path)
    assert targets[0].parents == (-1, 0, 1, 0, 3)

    def ask(jobs, done, backend="cpu"):
        return _jobs_and_threads(argparse.Namespace(jobs=jobs, backend=backend), entry, targets, [done])

    both = (2, max(1, cores // 2)) if cores >= 2 else (1, None)
    assert ask("auto", 0) == ask("auto", 1) == both  # state 0 missing, or solved and both branches left
    assert ask("auto", 2) == both                     # 10 N m and the valgus branch left
    assert ask("auto", 3) == (1, None)                # the valgus branch alone
    assert ask(2, 3) == (2, None)                     # asked for 2: one is left, so one process on every core
    assert ask(2, 0) == (2, max(1, cores // 2))
    assert ask("auto", 0, "cuda") == (1, None)
