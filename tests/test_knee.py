"""The parametric knee end to end on a coarse mesh (CI-sized): physics sanity, checkpoints, resume."""

import warnings

import numpy as np
import pytest

from tiknee.geometry.knee import KneeGeometry
from tiknee.geometry.knee_mesh import KneeMeshSettings, build_knee_mesh
from tiknee.io import RunFile
from tiknee.knee.materials import ligament_modulus
from tiknee.knee.sweep import SweepScenario, build, run_sweep
from tiknee.post import compartment_curves
from tiknee.post.report import PENETRATION_TOL_MM

H = 2.0  # mm: a coarse mesh (about 4700 soft-tissue hexahedra), CI-sized
MOMENTS = (0.0, 6.0, -3.0)


def test_mesh_parts_sets_and_lever_arms():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        km = build_knee_mesh(KneeGeometry(), KneeMeshSettings(element_size=H))
    mesh = km.mesh
    mesh.validate()
    for part in ("femur", "tibia", "fibula", "femoral_cartilage", "medial_tibial_cartilage",
                 "lateral_tibial_cartilage", "medial_meniscus", "lateral_meniscus", "mcl", "lcl", "acl", "pcl"):
        assert mesh.blocks[part].n_elements > 0, part
    x = mesh.nodes
    # the paper's frontal lever arms (Figure 13): plateau ends at 40 mm, collaterals at 45 mm
    assert (np.isclose(x[mesh.part_nodes("tibia")][:, 0].max(), 40.0)
            and np.isclose(x[mesh.part_nodes("tibia")][:, 0].min(), -40.0))
    assert abs(x[mesh.node_sets["mcl_tibial_insertion"]][:, 0].mean() - 44.5) < 0.6
    assert abs(x[mesh.node_sets["lcl_femoral_insertion"]][:, 0].mean() + 45.0) < 0.5
    # medial meniscus on the medial side, its horns toward the notch (C open laterally)
    horns = x[mesh.node_sets["medial_meniscus_horns"]]
    assert x[mesh.part_nodes("medial_meniscus")][:, 0].min() > 0 and horns[:, 0].mean() < 20.0
    # fibres are unit and horizontal-ish (circumferential)
    fib = km.fibres["medial_meniscus"]
    assert np.allclose(np.linalg.norm(fib, axis=1), 1.0) and np.abs(fib[:, 2]).max() < 0.5


def test_ligament_lengths_in_a_rigid_flexion_about_the_flexion_axis():
    """The femur flexed by the geometry equals the extended knee's tibia turned about the flexion
    axis; in that motion the collaterals are isometric, the ACL shortens and the PCL lengthens
    (the design rule of the femoral insertions, :func:`tiknee.geometry.knee._default_ligaments`)."""
    ext = KneeGeometry(flexion_deg=0.0)
    c = ext.flexion_axis_point
    assert np.isclose(c[2], 0.5 * (ext.medial.axis_z + ext.lateral.axis_z))

    def rot_x(deg):
        a = np.radians(deg)
        return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])

    angles = np.arange(0.0, 70.0, 5.0)
    strain = {}
    for lig in ext.ligaments:
        f, t = ext.femur_point(lig.femoral), np.asarray(lig.tibial)
        lengths = np.array([np.linalg.norm(f - (c + (t - c) @ rot_x(-a).T)) for a in angles])
        strain[lig.name] = lengths / lengths[0] - 1.0
        # the same length in the knee built at 20 deg (the femur turned instead of the tibia)
        flexed = KneeGeometry(flexion_deg=20.0)
        assert np.isclose(np.linalg.norm(flexed.femur_point(lig.femoral) - t), lengths[4], rtol=1e-12), lig.name
    for name in ("mcl", "lcl"):
        assert np.abs(strain[name]).max() < 1e-12, name
    assert np.all(np.diff(strain["acl"]) < 0) and -0.2 < strain["acl"][-1] < -0.05
    assert np.all(np.diff(strain["pcl"]) > 0) and 0.05 < strain["pcl"][-1] < 0.2


def test_table4_moduli_are_linear_in_the_moment():
    assert ligament_modulus("mcl", 15.0) == 10.0 and ligament_modulus("mcl", -15.0) == 60.0
    assert ligament_modulus("mcl", 0.0) == 43.0
    assert np.isclose(ligament_modulus("lcl", -7.5), 0.5 * (56.0 + 5.0))
    assert ligament_modulus("acl", 6.0, tuned=False) == 154.0
    with pytest.raises(KeyError, match="no Table 4 modulus"):
        ligament_modulus("patellar", 0.0)


def assert_tibia_balances(s, horns_carry=False):
    """Along the tibial axis, within 1 % of the axial load: the tibial contact forces balance the
    applied load plus the ligaments' axial components (the issue's test; with the horns sliding
    along the tibial axis nothing else reaches the tibia along it), and with the meniscal
    attachments added the whole balance closes. ``horns_carry``: fully tied horns (deformable
    bones) pass load straight to the bone, so only the whole balance is asserted."""
    axial = s["axial_N"]
    contact, lig, attach = s["tibial_contact_force"][2], s["ligament_force"][:, 2].sum(), s["attachment_force"][2]
    assert abs(axial + contact + lig + attach) < 0.01 * axial, (s["moment_Nm"], axial + contact + lig + attach)
    if not horns_carry:
        assert abs(axial + contact + lig) < 0.01 * axial, (s["moment_Nm"], -contact, axial + lig)


def assert_femur_takes_the_load(s):
    """The whole knee's balance: the load the tissues pass to the fixed femur equals the load on
    the tibia, the axial force and, about the frontal and axial directions, the applied moment plus
    the moment of the axial force at the displaced reference node (about the flexion direction the
    held rotation takes a reaction too)."""
    from tiknee.conventions import NM_TO_NMM, PROXIMAL_AXIS, varus_moment_vector

    force = s["axial_N"] * PROXIMAL_AXIS
    moment = varus_moment_vector(s["moment_Nm"] * NM_TO_NMM) + np.cross(s["tibia_u"], force)
    got = s["femur_load"]
    # N mm: the moment and the axial load at the plateau edge
    scale = abs(s["moment_Nm"]) * NM_TO_NMM + s["axial_N"] * 40.0
    assert np.allclose(got[:3], force, atol=0.01 * s["axial_N"]), (got[:3], force)
    assert np.allclose(got[4:], moment[1:], atol=0.01 * scale), (got[3:], moment)


def test_every_tissue_parameter_and_dimension_reaches_the_model():
    """Materials (Table 3, Table 4, ligament nu), dimensions and mesh sizes are fields of the
    scenario's dataclasses; changed there, they change the built model and the stored settings."""
    import dataclasses
    import json

    from tiknee.knee.materials import KneeMaterials
    from tiknee.knee.model import KneeModelSettings

    moduli = {k: dict(v) for k, v in KneeMaterials().ligament_moduli.items()}
    moduli["mcl"][15.0] = 12.0
    mats = KneeMaterials(cartilage_E=30.0, meniscus_E1=100.0, ligament_nu=0.4, ligament_moduli=moduli)
    geom = KneeGeometry(meniscus_rim_spring=50.0)
    sc = SweepScenario(element_size=H, moments_nm=(0.0,), model=KneeModelSettings(materials=mats), geometry=geom,
                       ligament_size=3.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = build(sc)
    groups = {g.part: g for g in knee.model.groups}
    assert groups["femoral_cartilage"].material.E == 30.0 and groups["medial_meniscus"].material.E1 == 100.0
    assert groups["acl"].material.nu == 0.4
    assert knee.ligament_materials(15.0)["mcl"].E == 12.0 and knee.ligament_materials(7.5)["mcl"].E == 0.5 * (43 + 12)
    sp = knee.model.springs
    for name, (a, b) in sp.ranges.items():
        assert np.isclose(sp.stiffness[a:b].sum(), 50.0), name
    assert knee.km.settings.ligament_size == 3.0
    stored = json.loads(json.dumps(dataclasses.asdict(sc)))
    assert stored["model"]["materials"]["cartilage_E"] == 30.0 and stored["geometry"]["meniscus_rim_spring"] == 50.0
    with pytest.raises(ValueError, match=r"ligament_moduli\['mcl'\]"):
        KneeMaterials(ligament_moduli={**moduli, "mcl": {0.0: 43.0, 15.0: 10.0}})
    for name, bad in (("collateral_prestrain", 0.6), ("cruciate_prestrain", float("nan")),
                      ("ligament_compression", 1.5)):  # the field named, not the bundle it reaches
        with pytest.raises(ValueError, match=rf"^KneeMaterials\.{name} = .*: expected a (strain|fraction) in"):
            KneeMaterials(**{name: bad})


@pytest.fixture(scope="module")
def coarse_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("knee")
    # the sweep's default tolerance (2e-3): the residual bounds the force balance to 0.2 %
    scenario = SweepScenario(element_size=H, moments_nm=MOMENTS, max_steps=15_000)
    assert scenario.tol_force <= 2e-3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = build(scenario)
        full = run_sweep(scenario, out / "full.h5", progress=False, knee=knee)
        part = run_sweep(scenario, out / "resumed.h5", progress=False, stop_after=2, knee=knee)
        with RunFile(part) as r:
            n_first = r.n_states
        run_sweep(scenario, part, resume=True, progress=False)  # a model built anew: all from the run file
    return full, part, n_first, knee


@pytest.mark.slow
def test_compartment_forces_follow_the_moment(coarse_run):
    full, *_ = coarse_run
    with RunFile(full) as r:
        c = compartment_curves(r)
    m = list(c.moment_Nm)
    i0, iv, ig = m.index(0.0), m.index(6.0), m.index(-3.0)
    assert c.medial_force[iv] > c.medial_force[i0] > c.medial_force[ig]
    assert c.lateral_force[ig] > c.lateral_force[i0] > c.lateral_force[iv]
    assert c.medial_peak_pressure[iv] > c.medial_peak_pressure[ig]


@pytest.mark.slow
def test_tibia_is_in_equilibrium_and_nothing_penetrates(coarse_run):
    full, *_ = coarse_run
    with RunFile(full) as r:
        for i in range(r.n_states):
            s = r.state(i)
            assert_tibia_balances(s)
            assert_femur_takes_the_load(s)
            for name, c in s["contact"].items():  # every contact node, in contact or not
                assert c["gap"].min(initial=0.0) > -PENETRATION_TOL_MM, name


@pytest.mark.slow
def test_resume_gives_the_uninterrupted_results(coarse_run):
    full, part, n_first, _ = coarse_run
    assert n_first == 2
    with RunFile(full) as a, RunFile(part) as b:
        assert a.n_states == b.n_states == len(MOMENTS)
        for i in range(a.n_states):
            sa, sb = a.state(i), b.state(i)
            assert np.array_equal(sa["u"], sb["u"]), i
            for name in sa["contact"]:
                assert np.array_equal(sa["contact"][name]["fn"], sb["contact"][name]["fn"]), (i, name)


@pytest.mark.slow
def test_deformable_bones_converge_and_balance(tmp_path):
    """The tibia and fibula as deformable T4 bone (tied cartilage, load through a distal
    coupling): every state reaches the sweep's tolerance, the tibia balances as with rigid bones
    and the compartments follow the moment."""
    from tiknee.knee.model import KneeModelSettings

    # 2 N m: the moment still moves the load medially (measured 97 -> 132 N medial, 118 -> 82 N
    # lateral) in 5050 increments; 6 N m took 9600 (the heavy deformable tibia is the slowest mode)
    moments = (0.0, 2.0)
    scenario = SweepScenario(element_size=2.5, moments_nm=moments, max_steps=20_000,
                             model=KneeModelSettings(rigid_bones=False))
    path = run_sweep(scenario, tmp_path / "deformable.h5", progress=False)
    with RunFile(path) as r:
        assert r.n_states == len(moments)
        assert {"tibia", "fibula"} <= set(r.parts) and r.parts["tibia"][0] == "tetra"
        for i in range(r.n_states):
            a, s = r.state_attrs(i), r.state(i)
            assert a["converged"] and a["residual"] <= scenario.tol_force, (i, a["residual"])
            assert_tibia_balances(s, horns_carry=True)
            assert_femur_takes_the_load(s)
        c = compartment_curves(r)
    assert c.medial_force[1] > c.medial_force[0] and c.lateral_force[1] < c.lateral_force[0]


@pytest.mark.slow
def test_bone_model_summary_reads_run_files(coarse_run, tmp_path):
    """The Table-2-style comparison on real run files: one run against itself differs by nothing."""
    from tiknee.post.studies import bone_rows, bone_table

    full, _, _, knee = coarse_run
    result = bone_rows({"rigid": full, "deformable": full})
    assert result["moments_Nm"] == list(MOMENTS)
    assert all(row["rmse"] == 0.0 and row["fse_pct"] == 0.0 for row in result["rows"])
    assert result["runs"]["rigid"]["converged"] == [True] * len(MOMENTS)
    assert result["runs"]["rigid"]["bone_elements"] > 0
    # against an interrupted run (its first state only): the common state is compared, the rest listed
    scenario = SweepScenario(element_size=H, moments_nm=MOMENTS, max_steps=15_000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = run_sweep(scenario, tmp_path / "one.h5", progress=False, stop_after=1, knee=knee)
    result = bone_rows({"rigid": full, "deformable": one})
    assert result["moments_Nm"] == [MOMENTS[0]] and result["not_compared_Nm"]["rigid"] == list(MOMENTS[1:])
    assert "Not compared" in bone_table(result)


@pytest.mark.slow
def test_tiknee_diagnose_reads_a_run_and_writes_its_report(coarse_run, tmp_path):
    """``tiknee diagnose --no-cause`` on the coarse run with Table 5's measurements at its moments:
    the report, the JSON and the figures are written, the force ratios say the sensor recorded
    less than the model carries, and no cause is sought (the cause is tested in
    test_diagnose_hidden.py)."""
    import json
    from pathlib import Path

    from test_cli import tiknee

    full, *_ = coarse_run
    table = (Path(__file__).parents[1] / "tiknee" / "data" / "mootanah2014_table5.csv").read_text().splitlines()
    header = next(ln for ln in table if ln.startswith("moment_Nm"))
    rows = [ln for ln in table if ln and ln[0] in "-0123456789" and float(ln.split(",")[0]) in MOMENTS]
    measured = tmp_path / "measured.csv"
    measured.write_text("\n".join([header, *rows]) + "\n")
    proc = tiknee("diagnose", "--measured", str(measured), "--run", str(full), "--no-cause", "--out",
                  str(tmp_path / "d"))
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "d" / "diagnosis.json").read_text())
    feats = {f["name"]: f for f in result["features"]}
    assert feats["force_ratio_medial"]["measured"] < 1 and feats["force_ratio_lateral"]["measured"] < 1
    assert result["cause"] is None and len(result["residuals"]) == 4 * len(MOMENTS)
    for name in ("diagnosis.md", "diagnosis_curves.png", "diagnosis_residuals.png"):
        assert (tmp_path / "d" / name).stat().st_size > 0
    assert "No cause is named" in (tmp_path / "d" / "diagnosis.md").read_text()
