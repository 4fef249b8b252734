"""Smoke tests: the scenarios' and scripts' builds run tiny."""

import json

import pytest

import verify_cantilever


@pytest.mark.slow
def test_verify_cantilever_main_writes_results(tmp_path):
    result = verify_cantilever.main(["--out", str(tmp_path), "--sizes", "2", "3", "--no-init"])
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["rows"][1]["error"] < saved["rows"][0]["error"]
    assert (tmp_path / "cantilever.vtu").stat().st_size > 0
    assert result["rate"] > 0


def test_mootanah2014_build_states_and_parents():
    from tiknee.knee.scenario import SweepScenario

    sc = SweepScenario(element_size=2.0, moments_nm=(0, 1, 2, -1, -2))
    assert sc.moments_nm == (0.0, 1.0, 2.0, -1.0, -2.0)
    assert sc.parents() == [-1, 0, 1, 0, 3]  # the valgus branch starts from the 0 N m state
    full = SweepScenario()
    assert len(full.moments_nm) == 31 and full.element_size == 1.0
    import pytest

    with pytest.raises(ValueError, match="first state must be 0"):
        SweepScenario(moments_nm=(1.0, 0.0))
    assert full.damping == "kinetic"
    with pytest.raises(ValueError, match="expected 'kinetic' or 'adaptive'"):
        SweepScenario(damping="fire")
    assert full.screen_every is None and SweepScenario(screen_every=10).screen_every == 10
    with pytest.raises(ValueError, match=r"SweepScenario.screen_every = 0: expected None or an integer >= 1"):
        SweepScenario(screen_every=0)


def test_mesh_sensitivity_build_and_table():
    from tiknee.studies import mesh_sensitivity

    scs = mesh_sensitivity.build()
    assert [s.element_size for s in scs] == [2.0, 1.5, 1.0, 0.75]
    rows = [{"element_size_mm": h, "femoral_cartilage": 1, "tibial_cartilage": 1, "menisci": 1, "max_peak_MPa": p,
             "change_vs_finest_pct": 100 * (p - 1.0), "steps": [10], "wall_s": 1.0}
            for h, p in ((2.0, 1.2), (1.0, 1.0))]
    from tiknee.post.studies import mesh_table

    text = mesh_table(rows)
    assert "+20.00" in text and text.index("| 2 |") < text.index("| 1 |")


@pytest.fixture(scope="module")
def flexion():
    """A passive-flexion scenario of two angles on a coarse knee, built once for the tests below
    (its femoral cartilage extended as for 30 degrees, so that the build test can check it)."""
    from tiknee.studies import passive_flexion

    sc = passive_flexion.PassiveFlexionScenario(angles_deg=(0.0, 5.0), element_size=2.5,
                                                geometry=passive_flexion.default_geometry((0.0, 30.0)))
    return sc, passive_flexion.build(sc.element_size, sc.angles_deg, sc.axial_n, sc.geometry, sc.materials)


@pytest.mark.slow
def test_passive_flexion_build_prescribes_flexion_and_follows_the_tibia(flexion):
    import numpy as np

    _, (knee, states) = flexion
    (a0, c0), (a1, c1) = states
    b = knee.tibia
    t = np.radians(5.0)
    assert c0.body_u[b, 3] == 0.0 and np.isclose(c1.body_u[b, 3], -t)
    assert np.allclose(c1.body_load[b, :3], 20.0 * np.array([0.0, np.sin(t), np.cos(t)]))
    # the femoral cartilage reaches back past the largest angle (built as for 30 degrees)
    x = knee.km.mesh.nodes[knee.km.mesh.part_nodes("femoral_cartilage")]
    assert x[:, 1].min() < -25.0
    # the ligaments keep their 0 N m moduli at every angle, through each state's Control
    assert all(c.materials["mcl"].E == knee.ligament_materials(0.0)["mcl"].E for _, c in states)


@pytest.mark.slow
def test_passive_flexion_run_file_resumes_to_the_uninterrupted_result(tmp_path, flexion):
    """Each solved angle is written to the run file; a run stopped after one angle and resumed
    gives the same displacements and kinematics, bit for bit, as one uninterrupted run (all three
    on one built model, each with a solver of its own)."""
    import numpy as np

    from tiknee.io import RunFile
    from tiknee.studies import passive_flexion

    sc, built = flexion
    whole, part = tmp_path / "whole" / "run.h5", tmp_path / "part" / "run.h5"
    assert passive_flexion.solve(sc, whole, built=built) == (None, 2)
    assert passive_flexion.solve(sc, part, stop_after=1, built=built) == (None, 1)
    assert passive_flexion.solve(sc, part, resume=True, built=built) == (None, 2)
    with RunFile(whole) as a, RunFile(part) as b:
        assert a.n_states == b.n_states == 2 and a.meta["scenario_name"] == "passive_flexion"
        for key in ("u", "kinematics", "ligament_force"):
            assert np.array_equal(a.state(1)[key], b.state(1)[key]), key
    from tiknee.post.report import make_report

    report = make_report(part, tmp_path / "report")  # tiknee report reads every run the runner writes
    assert "flexion 5 deg" in report.read_text() and not (tmp_path / "report" / "fig11_normalised.png").exists()
    from tiknee.post.studies import flexion_rows

    rows = flexion_rows(part)
    assert [r["prescribed_flexion_deg"] for r in rows] == [0.0, 5.0]
    assert abs(rows[1]["flexion_deg"] - 5.0) < 0.05 and rows[1]["medial_force_N"] > 0
    written = passive_flexion.summarise(sc, part.parent)  # what ``tiknee run passive_flexion`` writes
    assert all(p.exists() for p in written) and "| 5 |" in (part.parent / "passive_flexion.md").read_text()


def test_bone_model_builds_both_scenarios_and_compares_like_table2():
    from types import SimpleNamespace

    import numpy as np
    import pytest

    from tiknee.post.studies import bone_compare, bone_table
    from tiknee.studies import bone_model

    scs = bone_model.build(element_size=2.0, moments=(0, 5, -5))
    assert scs["rigid"].model.rigid_bones and not scs["deformable"].model.rigid_bones
    # deformable bones tie the horns fully: the rigid run too, so that only the bones differ
    assert not scs["rigid"].model.horns_slide and not scs["deformable"].model.horns_slide
    assert scs["rigid"].moments_nm == scs["deformable"].moments_nm == (0.0, 5.0, -5.0)
    m = np.array([0.0, 5.0, -5.0])

    def curves(shift):
        return SimpleNamespace(moment_Nm=m, lateral_force=np.array([150.0, 80.0, 220.0]) + shift,
                               medial_force=np.array([200.0, 300.0, 120.0]) - shift,
                               lateral_peak_pressure=np.array([1.0, 0.8, 1.4]),
                               medial_peak_pressure=np.array([1.2, 1.9, 0.9]),
                               medial_share=np.array([57.0, 79.0, 35.0]))

    kin = {"rigid": np.zeros((3, 6)), "deformable": np.full((3, 6), 0.1)}
    res = bone_compare({"rigid": curves(0.0), "deformable": curves(3.0)}, kin, {"rigid": m, "deformable": m})
    lat = next(r for r in res["rows"] if r["quantity"] == "lateral_force")
    # RMSE of a uniform 3 N shift is 3 N; FSE over the larger maximum (223 N)
    assert lat["rmse"] == pytest.approx(3.0) and lat["fse_pct"] == pytest.approx(300.0 / 223.0)
    assert next(r for r in res["rows"] if r["quantity"] == "medial_peak_pressure")["rmse"] == 0.0
    assert res["kinematics_max_abs_diff"]["varus_deg"] == pytest.approx(0.1)
    assert "| %FSE |" in bone_table(res)
    with pytest.raises(ValueError, match="different states"):
        bone_compare({"rigid": curves(0.0), "deformable": curves(0.0)}, kin, {"rigid": m, "deformable": m[:2]})


def test_tiknee_run_options_reach_the_scenario():
    from tiknee.cli import build_parser, scenario_from_args

    parse = build_parser().parse_args
    default = scenario_from_args(parse(["run", "mootanah2014"]))
    assert default.model.rigid_bones and default.element_size == 1.0 and len(default.moments_nm) == 31
    sc = scenario_from_args(parse(["run", "mootanah2014", "--bones", "deformable", "--element-size", "2",
                                   "--moments", "0,3,-3", "--damping", "adaptive", "--tol-force", "5e-3"]))
    assert not sc.model.rigid_bones and sc.element_size == 2.0 and sc.moments_nm == (0.0, 3.0, -3.0)
    assert sc.damping == "adaptive" and sc.tol_force == 5e-3
    assert default.model.tuned_ligaments
    sc = scenario_from_args(parse(["run", "mootanah2014", "--untuned-ligaments", "--bones", "deformable"]))
    assert not sc.model.tuned_ligaments and not sc.model.rigid_bones
    assert default.model.horns_slide
    assert not scenario_from_args(parse(["run", "mootanah2014", "--horns", "fixed"])).model.horns_slide


def test_cuda_backend_runs_on_cuda_or_refuses_to_start():
    """Taichi falls back to the CPU, with a warning only, when CUDA is missing: init_taichi must
    either start on CUDA or refuse, and ``tiknee run --backend cuda`` then exits 2 before any
    build (a fresh process each: one Taichi runtime per process)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = ("from tiknee.cli import BackendError, init_taichi\n"
            "try:\n    print('ARCH', init_taichi('cuda'))\nexcept BackendError as err:\n    print('REFUSED', err)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=root)
    assert proc.returncode == 0, proc.stderr
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith(("ARCH", "REFUSED"))][-1]
    if line.startswith("ARCH"):
        assert line == "ARCH cuda"
        return
    assert "fell back to the CPU" in line and "--backend cpu" in line
    proc = subprocess.run([sys.executable, "-m", "tiknee.cli", "run", "mootanah2014", "--backend", "cuda",
                           "--moments", "0", "--out", "unused"], capture_output=True, text=True, timeout=120, cwd=root)
    assert proc.returncode == 2 and "backend 'cuda' was asked for" in proc.stderr
    assert not (root / "unused").exists()


def test_bench_elements_orders_load_the_same_field():
    """The element benchmark's two numberings of one box: same element count, the same nodal
    forces to rounding (1e-12 of the largest: only the gather's summation order differs), and
    the locality order's elements closer together in node ids (median span under half the
    generator's one-layer span: 45 against 155 on this 2145-node box, 87 against 3193 at 1e6
    elements)."""
    import numpy as np

    import bench_elements
    from tiknee.mesh import median_node_span

    cases = {o: bench_elements.build("T4", "neo_hookean", 10_000, order=o) for o in ("generator", "locality")}
    forces = {}
    for order, case in cases.items():
        bench_elements.update(case)
        forces[order] = bench_elements.generator_numbering(case, case.f.to_numpy())
    assert cases["generator"].n_elem == cases["locality"].n_elem > 5000
    scale = np.abs(forces["generator"]).max()
    assert scale > 0
    assert np.abs(forces["locality"] - forces["generator"]).max() <= 1e-12 * scale
    spans = {o: median_node_span(bench_elements.make_mesh("T4", 10_000, o)[0]) for o in cases}
    assert spans["locality"] < 0.5 * spans["generator"]


def test_bench_kernel_ab_times_each_checkout_in_turn(tmp_path):
    """The A/B kernel timer on this checkout against itself (two roots, one round, a 1000-element
    box): one finite positive time per case and root, ratio 1 for the first root, the JSON written;
    a folder that is not a checkout is refused by name before anything runs."""
    import math
    from pathlib import Path

    import pytest

    import bench_kernel_ab

    root = Path(bench_kernel_ab.__file__).resolve().parent.parent
    bench_kernel_ab.main([str(root), str(root), "--rounds", "1", "--reps", "3",
                          "--case", "T4:neo_hookean:1000", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "bench_kernel_ab_t1.json").read_text())
    rows = data["summary"]["T4:neo_hookean:1000"]
    assert len(rows) == 2 and rows[0]["ratio_to_first"] == 1.0
    assert all(math.isfinite(r["best_ns"]) and r["best_ns"] > 0 for r in rows)
    assert data["meta"]["checkouts"][0]["commit"] == data["meta"]["checkouts"][1]["commit"]
    with pytest.raises(SystemExit, match="not a tiknee checkout"):
        bench_kernel_ab.main([str(tmp_path), "--rounds", "1"])


def test_bench_estimate_blas_alternates_and_puts_the_limit_back():
    """The BLAS A/B of the step estimate on a small layer, one round: a finite positive time each
    way, the same omega to round-off, and the module's limit in place again afterwards."""
    import math

    import bench_estimate_blas
    from tiknee.solver import timestep

    limit = timestep.one_blas_thread
    rec = bench_estimate_blas.run(h_min=0.6, rounds=1)
    assert timestep.one_blas_thread is limit
    assert all(len(rec[k]) == 1 and math.isfinite(rec[k][0]) and rec[k][0] > 0
               for k in ("one_thread", "default_threads"))
    omega = rec["omega"]
    assert omega["one_thread"] > 0 and omega["default_threads"] == pytest.approx(omega["one_thread"], rel=1e-9)


@pytest.mark.slow
def test_bench_creep_jumps_runs_a_case_both_ways(tmp_path):
    """The creep-jump A/B on the coarse knee's 0 N m state: both runs read back, and where no jump
    is taken (this state creeps too little) the answers are bitwise those without jumps."""
    import bench_creep_jumps

    out = bench_creep_jumps.run_case("3mm", tmp_path, {"moments_nm": (0.0,)})
    assert out["plain"]["creep_jumps"] == [0] and out["jumps"]["creep_jumps"] == [0]
    assert out["jumps"]["n_steps"] == out["plain"]["n_steps"]
    d = out["against_plain"]
    assert d["medial_force_max_abs_N"] == 0.0 and d["lateral_force_max_abs_N"] == 0.0


@pytest.mark.slow
def test_profile_knee_times_every_phase(tmp_path):
    """One coarse state profiled: every element group, contact pass and integrator phase is timed
    once per increment, the increments match the run file's, and the phases (disjoint in time)
    add up to no more than the wall time."""
    import h5py

    import profile_knee

    res = profile_knee.main(["--out", str(tmp_path), "--element-size", "3", "--moments", "0", "--no-init"])
    rows = {r["phase"]: r for r in res["rows"]}
    with h5py.File(tmp_path / "run.h5", "r") as f:
        steps = sum(int(s.attrs["n_steps"]) for s in f["states"].values())
    assert res["increments"] == steps > 0
    per_increment = [p for p in rows if p.startswith(("internal forces", "contact: ", "gather", "ties", "damping",
                                                       "rigid bodies", "node update"))]
    assert {p for p in per_increment if p.startswith("internal forces: femoral_cartilage")}
    assert any(p.startswith("contact: ") for p in per_increment)
    assert all(rows[p]["calls"] == steps for p in per_increment)
    timed = sum(r["total_s"] for r in res["rows"] if not r["phase"].startswith("other"))
    assert 0 < timed <= res["wall_s"]
    assert abs(sum(g["share"] for g in res["groups"].values()) - 1.0) < 1e-9
    assert (tmp_path / "profile.md").read_text().startswith("# Where the time goes")
