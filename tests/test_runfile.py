"""Round trip of the HDF5 run file: RunWriter -> RunFile, resume, refusals, a killed run."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import tiknee
from tiknee.io import KINEMATICS_NAMES, SCHEMA, UNITS, RunFile, RunFileError, RunWriter, ScenarioMismatchError

SCENARIO = {"name": "tiny", "moments_Nm": [0.0, 5.0], "axial_N": 374.0,
            "solver": {"tol_force": 1e-4, "damping": "adaptive"}}


def _mesh():
    """Two hexahedra side by side: 3 x 2 x 2 nodes."""
    x, y, z = np.meshgrid([0.0, 1.0, 2.0], [0.0, 1.0], [0.0, 1.0], indexing="ij")
    nodes = np.column_stack([x.ravel(), y.ravel(), z.ravel()])

    def nid(i, j, k):
        return (i * 2 + j) * 2 + k

    cells = np.array([[nid(i, 0, 0), nid(i + 1, 0, 0), nid(i + 1, 1, 0), nid(i, 1, 0),
                       nid(i, 0, 1), nid(i + 1, 0, 1), nid(i + 1, 1, 1), nid(i, 1, 1)] for i in (0, 1)])
    top = np.array([[nid(i, 0, 1), nid(i + 1, 0, 1), nid(i + 1, 1, 1), nid(i, 1, 1)] for i in (0, 1)])
    bottom = np.array([[nid(0, 0, 0), nid(1, 0, 0), nid(1, 1, 0)]])
    return nodes, cells, top, bottom


def _create(path, scenario=SCENARIO):
    nodes, cells, top, bottom = _mesh()
    slave = np.unique(top)
    return RunWriter.create(
        path,
        mesh_nodes=nodes,
        parts={"tibial_cartilage": ("hexahedron", cells)},
        node_sets={"top": slave, "fixed": np.array([0, 2])},
        surfaces={"top": top, "bottom": bottom},
        model_attrs={"knee_centre": [1.0, 0.5, 1.0], "medial_axis": [1.0, 0.0, 0.0],
                     "anterior_axis": [0.0, 1.0, 0.0], "proximal_axis": [0.0, 0.0, 1.0]},
        landmarks={"tibial_origin": [1.0, 0.5, 0.0]},
        contact_passes={"tf": {"slave_nodes": slave, "slave_area": np.linspace(0.1, 0.6, slave.size),
                               "slave_surface": "top", "master_surface": "bottom", "tibial": True}},
        ligament_names=["ACL", "MCL"],
        scenario_name="tiny",
        scenario=scenario,
        metadata={"backend": "cpu", "precision": "f64"},
    )


def _state(i, n_nodes=12, k=6):
    rng = np.random.default_rng(i)
    attrs = {"name": f"m{5 * i}", "moment_Nm": 5.0 * i, "axial_N": 374.0, "n_steps": 100 + i, "time": 0.1 * i,
             "residual": 1e-5 * (i + 1), "disp_change": 1e-7, "kinetic_energy": 1e-6, "internal_energy": 2.0,
             "ke_ie_ratio": 5e-7, "wall_s": 1.5, "dt": 1e-6}
    data = {"u": rng.normal(size=(n_nodes, 3)),
            "contact": {"tf": {"fn": rng.random(k), "pressure": rng.random(k), "gap": -rng.random(k)}},
            "ligament_force": rng.normal(size=(2, 3)), "kinematics": rng.normal(size=6),
            "attachment_force": rng.normal(size=3)}
    restart = {"v": rng.normal(size=(n_nodes, 3)), "lam": rng.random(k), "step": np.array([7])}
    return attrs, data, restart


def _write_two(path):
    states = [_state(0), _state(1)]
    with _create(path) as w:
        for i, (a, d, r) in enumerate(states):
            w.write_state(i, a, d, r)
    return states


def test_round_trip(tmp_path):
    path = tmp_path / "run.h5"
    states = _write_two(path)
    nodes, cells, top, bottom = _mesh()
    with RunFile(path) as run:
        assert run.n_states == 2
        meta = run.meta
        assert meta["schema"] == SCHEMA and meta["tiknee_version"] == tiknee.__version__
        assert meta["units"] == UNITS and meta["scenario"] == SCENARIO and meta["scenario_name"] == "tiny"
        assert meta["backend"] == "cpu" and meta["precision"] == "f64" and meta["created"].endswith("+00:00")
        np.testing.assert_array_equal(run.nodes, nodes)
        assert run.nodes.dtype == np.float64
        ct, c = run.parts["tibial_cartilage"]
        assert ct == "hexahedron" and c.dtype == np.int64
        np.testing.assert_array_equal(c, cells)
        np.testing.assert_array_equal(run.surfaces["top"], top)
        np.testing.assert_array_equal(run.surfaces["bottom"], bottom)
        np.testing.assert_array_equal(run.node_sets["fixed"], [0, 2])
        np.testing.assert_array_equal(run.landmarks["tibial_origin"], [1.0, 0.5, 0.0])
        m = run.model_attrs
        assert m["n_elements"] == 2 and m["n_nodes"] == 12
        np.testing.assert_array_equal(m["knee_centre"], [1.0, 0.5, 1.0])
        np.testing.assert_array_equal(m["proximal_axis"], [0.0, 0.0, 1.0])
        cp = run.contact_passes["tf"]
        assert cp["slave_surface"] == "top" and cp["master_surface"] == "bottom" and cp["tibial"] is True
        np.testing.assert_array_equal(cp["slave_nodes"], np.unique(top))
        np.testing.assert_array_equal(cp["slave_area"], np.linspace(0.1, 0.6, 6))
        assert run.ligament_names == ["ACL", "MCL"]
        np.testing.assert_array_equal(run.moments, [0.0, 5.0])
        for i, (a, d, r) in enumerate(states):
            s = run.state(i)
            assert s["complete"] is True
            assert {k: s[k] for k in a} == a
            np.testing.assert_array_equal(s["u"], d["u"])
            for key in ("fn", "pressure", "gap"):
                np.testing.assert_array_equal(s["contact"]["tf"][key], d["contact"]["tf"][key])
            for key in ("ligament_force", "kinematics", "attachment_force"):
                np.testing.assert_array_equal(s[key], d[key])
            assert "restart" not in s
            got = run.state(i, restart=True)["restart"]
            assert set(got) == set(r)
            for key in r:
                np.testing.assert_array_equal(got[key], r[key])
    with h5py.File(path, "r") as f:
        assert list(f["states/0001/kinematics"].attrs["names"]) == list(KINEMATICS_NAMES)
        assert f["states/0001/u"].dtype == np.float64
        assert list(f["states/0001"].attrs)[-1] == "complete"  # written last


def test_resume_drops_incomplete_state(tmp_path):
    path = tmp_path / "run.h5"
    states = _write_two(path)
    with h5py.File(path, "r+") as f:  # a run killed while writing state 2
        g = f.create_group("states/0002")
        g.create_dataset("u", data=np.zeros((12, 3)))
        g.attrs["moment_Nm"] = 10.0
    with RunFile(path) as run:
        assert run.n_states == 2  # the reader ignores it
    with RunWriter.resume(path, json.loads(json.dumps(SCENARIO))) as w:
        assert w.n_complete == 2
        assert w.state_attrs(1)["moment_Nm"] == 5.0
        np.testing.assert_array_equal(w.restart(1)["v"], states[1][2]["v"])
        a, d, r = _state(2)
        w.write_state(2, a, d, r)
    with h5py.File(path, "r") as f:
        assert sorted(f["states"]) == ["0000", "0001", "0002"]
    with RunFile(path) as run:
        np.testing.assert_array_equal(run.moments, [0.0, 5.0, 10.0])


def test_resume_with_other_scenario_names_the_keys(tmp_path):
    path = tmp_path / "run.h5"
    _write_two(path)
    other = {**SCENARIO, "axial_N": 400.0, "solver": {"tol_force": 1e-4, "damping": "kinetic"}}
    with pytest.raises(ScenarioMismatchError, match=r"axial_N.*solver\.damping"):
        RunWriter.resume(path, other)


def test_resume_in_other_precision_or_arch_is_refused(tmp_path):
    path = tmp_path / "run.h5"
    _write_two(path)  # made with precision f64 on the cpu backend, no arch recorded
    with pytest.raises(ScenarioMismatchError, match=r"precision 'f64', resumed with 'f32'"):
        RunWriter.resume(path, SCENARIO, {"precision": "f32"})
    with h5py.File(path, "r+") as f:
        f.attrs["arch"] = "x64"
    with pytest.raises(ScenarioMismatchError, match=r"arch 'x64', resumed with 'cuda'"):
        RunWriter.resume(path, SCENARIO, {"precision": "f64", "arch": "cuda"})
    with RunWriter.resume(path, SCENARIO, {"precision": "f64", "arch": "x64", "backend": "cpu"}) as w:
        assert w.n_complete == 2  # the same precision and arch: resumed


def test_complete_state_is_not_overwritten(tmp_path):
    path = tmp_path / "run.h5"
    _write_two(path)
    with RunWriter.resume(path, SCENARIO) as w:
        a, d, r = _state(1)
        with pytest.raises(RunFileError, match="state 1 is complete"):
            w.write_state(1, a, d, r)
        with pytest.raises(RunFileError, match="next index is 2"):
            w.write_state(5, *_state(5))


def test_bad_state_data_is_refused(tmp_path):
    with _create(tmp_path / "run.h5") as w:
        a, d, r = _state(0)
        with pytest.raises(RunFileError, match="missing attrs \\['wall_s'\\]"):
            w.write_state(0, {k: v for k, v in a.items() if k != "wall_s"}, d, r)
        with pytest.raises(RunFileError, match="contact/tf/fn shape"):
            w.write_state(0, a, {**d, "contact": {"tf": {"fn": np.zeros(5)}}}, r)
        assert w.n_complete == 0


def test_create_checks_model(tmp_path):
    nodes, cells, top, _ = _mesh()
    common = dict(mesh_nodes=nodes, scenario_name="x", scenario={},
                  model_attrs={"knee_centre": [0, 0, 0], "medial_axis": [1, 0, 0],
                               "anterior_axis": [0, 1, 0], "proximal_axis": [0, 0, 1]})
    with pytest.raises(RunFileError, match="part 'p': 4 nodes per hexahedron"):
        RunWriter.create(tmp_path / "a.h5", parts={"p": ("hexahedron", cells[:, :4])}, **common)
    bad = {**common, "model_attrs": {**common["model_attrs"], "medial_axis": [2, 0, 0]}}
    with pytest.raises(RunFileError, match="medial_axis.*not a unit vector"):
        RunWriter.create(tmp_path / "b.h5", parts={"p": ("hexahedron", cells)}, **bad)
    assert not (tmp_path / "a.h5").exists() and not (tmp_path / "b.h5").exists()
    RunWriter.create(tmp_path / "c.h5", parts={"p": ("hexahedron", cells)}, **common).close()
    with pytest.raises(FileExistsError, match="c.h5"):
        RunWriter.create(tmp_path / "c.h5", parts={"p": ("hexahedron", cells)}, **common)


def test_reader_errors_name_file_and_group(tmp_path):
    path = tmp_path / "run.h5"
    _write_two(path)
    with h5py.File(path, "r+") as f:
        del f["model/landmarks"]
    with RunFile(path) as run:
        with pytest.raises(RunFileError, match=r"run\.h5: missing group /model/landmarks"):
            run.landmarks
        with pytest.raises(RunFileError, match="no complete state 7"):
            run.state(7)


@pytest.mark.parametrize("where", ["building the new file", "writing its bytes"])
def test_killed_process_keeps_finished_states(tmp_path, where):
    """A writer process that dies (os._exit, no clean-up) in the middle of writing state 2 keeps
    states 0 and 1: killed while the new version of the file is built (in memory) or while its
    bytes go to disk (half of them written to ``run.h5.part``, which a resume removes)."""
    path = tmp_path / "run.h5"
    die = {
        "building the new file": """
write_tree = rf._write_tree
def die(group, data, where, **options):
    write_tree(group, {k: data[k] for k in list(data)[:1]}, where, **options)
    os._exit(3)
rf._write_tree = die
""",
        "writing its bytes": """
def die(fd):
    os.ftruncate(fd, os.fstat(fd).st_size // 2)
    os._exit(3)
os.fsync = die
""",
    }[where]
    script = f"""
import os, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
import test_runfile as t
import tiknee.io.runfile as rf
w = t._create({str(path)!r})
for i in range(2):
    w.write_state(i, *t._state(i))
{die}
w.write_state(2, *t._state(2))
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 3, proc.stderr
    part = path.with_name("run.h5.part")
    assert part.exists() == (where == "writing its bytes")
    with RunFile(path) as run:
        assert run.n_states == 2
        np.testing.assert_array_equal(run.state(1)["u"], _state(1)[1]["u"])
    with RunWriter.resume(path, SCENARIO) as w:
        assert w.n_complete == 2
    assert not part.exists()


def test_restart_arrays_are_compressed_and_only_those_kept_that_a_resume_needs(tmp_path):
    path = tmp_path / "run.h5"
    with _create(path) as w:
        for i in range(3):
            a, d, r = _state(i)
            w.write_state(i, a, d, r, keep_restarts=[0])  # state 0 is a branch point; each new one kept
    with h5py.File(path, "r") as f:
        assert "restart" in f["states/0000"] and "restart" not in f["states/0001"] and "restart" in f["states/0002"]
        v = f["states/0002/restart/v"]
        assert v.compression == "gzip" and v.shuffle
    with RunFile(path) as run:
        np.testing.assert_array_equal(run.state(0, restart=True)["restart"]["v"], _state(0)[2]["v"])
        np.testing.assert_array_equal(run.state(1)["u"], _state(1)[1]["u"])  # results stay


def test_a_failed_state_is_recorded_and_a_later_state_clears_it(tmp_path):
    path = tmp_path / "run.h5"
    _write_two(path)
    with RunWriter.resume(path, SCENARIO) as w:
        w.record_failure(2, "m10", "NotConvergedError", "no convergence in 40000 increments")
    with RunFile(path) as run:
        assert run.n_states == 2 and run.failure == {"state": 2, "name": "m10", "error": "NotConvergedError",
                                                     "message": "no convergence in 40000 increments"}
    with RunWriter.resume(path, SCENARIO) as w:
        w.write_state(2, *_state(2))
    with RunFile(path) as run:
        assert run.n_states == 3 and run.failure is None


@pytest.mark.parametrize("content", [b"", b"\x89HDF\r\n\x1a\n" + bytes(100), bytes(range(256)) * 8])
def test_unreadable_bytes_are_one_run_file_error(tmp_path, content):
    path = tmp_path / "bad.h5"
    path.write_bytes(content)
    with pytest.raises(RunFileError, match=r"bad\.h5: "):
        RunFile(path)


def test_a_full_disk_keeps_the_states_written_before_it(tmp_path):
    """On a 1 MiB file system (tmpfs; root only) states of 0.1 MB are written until the disk is
    full: the write fails with RunFileWriteError saying so, the file keeps every earlier state and
    no partial file is left."""
    from tiknee.io import RunFileWriteError

    mount = tmp_path / "small"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True).returncode:
        pytest.skip("no small file system can be mounted here (needs root)")
    try:
        path = mount / "run.h5"
        rng = np.random.default_rng(3)
        with _create(path) as w:
            with pytest.raises(RunFileWriteError, match="No space left on device"):
                for i in range(100):
                    a, d, _ = _state(i)
                    d["extra"] = rng.normal(size=12_500)  # 0.1 MB, incompressible
                    w.write_state(i, a, d)
            written = w.n_complete
        assert 1 <= written < 100
        assert not (mount / "run.h5.part").exists()
        with RunFile(path) as run:
            assert run.n_states == written
            np.testing.assert_array_equal(run.state(written - 1)["u"], _state(written - 1)[1]["u"])
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)
