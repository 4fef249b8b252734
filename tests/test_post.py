"""Post-processing from synthetic run files: compartment sums, Table 5 comparison, lift-off, report."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from tiknee.data import load_table5
from tiknee.io import RunFile, RunWriter
from tiknee.post import (
    CompartmentCurves, compare_with_table5, compartment_curves, lift_off_moment, make_report, pressure_maps,
    table5_curves,
)

# Plateau axes: medial = -y, anterior = +x, proximal = +z (not the global x, to catch an axis mix-up).
MEDIAL, ANTERIOR, PROXIMAL = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
ROOT = Path(__file__).resolve().parents[1]  # subprocesses import tiknee from the source tree
NX, NY = 7, 9  # x (anterior) from -15 to 15, y (lateral -> medial is -y) from -20 to 20: row y = 0 is on the plane


def _slab(z0, z1, offset):
    x, y, z = np.meshgrid(np.linspace(-15, 15, NX), np.linspace(-20, 20, NY), [z0, z1], indexing="ij")
    nodes = np.column_stack([x.ravel(), y.ravel(), z.ravel()])

    def nid(i, j, k):
        return offset + (i * NY + j) * 2 + k

    cells, top, bottom = [], [], []
    for i in range(NX - 1):
        for j in range(NY - 1):
            q = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
            cells.append([nid(a, b, 0) for a, b in q] + [nid(a, b, 1) for a, b in q])
            top.append([nid(a, b, 1) for a, b in q])
            bottom.append([nid(a, b, 0) for a, b in q])
    return nodes, np.array(cells), np.array(top), np.array(bottom)


def _geometry():
    tib_nodes, tib_cells, tib_top, _ = _slab(-2.0, 0.0, 0)
    fem_nodes, fem_cells, _, fem_bottom = _slab(0.0, 2.0, tib_nodes.shape[0])
    nodes = np.vstack([tib_nodes, fem_nodes])
    slave = np.unique(tib_top)
    side = -nodes[slave, 1]  # dot(X - 0, MEDIAL)
    return dict(nodes=nodes, tib_cells=tib_cells, fem_cells=fem_cells, tib_top=tib_top, fem_bottom=fem_bottom,
                slave=slave, med=side > 0, lat=side < 0, plane=side == 0, fem_slave=np.unique(fem_bottom))


def _write_run(path, moments, medial, lateral, p_med, p_lat, plane_force=None, plane_pressure=None):
    """A run whose tibial pass 'tf' carries 90 % of each compartment's force (on the nodes that are not
    slaves of 'tm') and pass 'tm' (every other tibial node) 10 %; the femoral pass 'ft' must not count; pressures
    rise to exactly p_med / p_lat on one node per side."""
    g = _geometry()
    slave, n = g["slave"], g["nodes"].shape[0]
    tm_slave = slave[::2]
    passes = {
        "tf": {"slave_nodes": slave, "slave_area": np.full(slave.size, 25.0), "slave_surface": "tibia_top",
               "master_surface": "femur_bottom", "tibial": True},
        "tm": {"slave_nodes": tm_slave, "slave_area": np.full(tm_slave.size, 25.0), "slave_surface": "tibia_top",
               "master_surface": "femur_bottom", "tibial": True},
        "ft": {"slave_nodes": g["fem_slave"], "slave_area": np.full(g["fem_slave"].size, 25.0),
               "slave_surface": "femur_bottom", "master_surface": "tibia_top", "tibial": False},
    }
    writer = RunWriter.create(
        path, mesh_nodes=g["nodes"], parts={"tibial_cartilage": ("hexahedron", g["tib_cells"]),
                                            "femoral_cartilage": ("hexahedron", g["fem_cells"])},
        surfaces={"tibia_top": g["tib_top"], "femur_bottom": g["fem_bottom"]},
        model_attrs={"knee_centre": [0.0, 0.0, 0.0], "medial_axis": MEDIAL, "anterior_axis": ANTERIOR,
                     "proximal_axis": PROXIMAL},
        contact_passes=passes, ligament_names=["ACL", "PCL", "MCL", "LCL"], scenario_name="synthetic",
        scenario={"moments_Nm": list(map(float, moments)), "axial_N": 374.0}, metadata={"backend": "none"},
    )
    med, lat, plane = g["med"], g["lat"], g["plane"]
    in_tm = np.isin(slave, tm_slave)
    frac = np.linspace(0.3, 1.0, slave.size)  # pressure profile; each side's largest node is scaled to 1
    with writer:
        for i, m in enumerate(moments):
            fn = np.zeros(slave.size)
            fn[med & ~in_tm] = 0.9 * medial[i] / np.count_nonzero(med & ~in_tm)
            fn[lat & ~in_tm] = 0.9 * lateral[i] / np.count_nonzero(lat & ~in_tm)
            fn_tm = np.zeros(tm_slave.size)
            fn_tm[med[in_tm]] = 0.1 * medial[i] / np.count_nonzero(med[in_tm])
            fn_tm[lat[in_tm]] = 0.1 * lateral[i] / np.count_nonzero(lat[in_tm])
            pressure = np.zeros(slave.size)
            pressure[med] = p_med[i] * frac[med] / frac[med].max()
            pressure[lat] = p_lat[i] * frac[lat] / frac[lat].max()
            if plane_force is not None:
                fn[plane] = plane_force[i] / np.count_nonzero(plane)
                pressure[plane] = plane_pressure[i]
            u = np.zeros((n, 3))
            u[slave, 2] = -0.01 * pressure
            writer.write_state(
                i,
                {"name": f"M{m:+g}", "moment_Nm": float(m), "axial_N": 374.0, "n_steps": 1000 + 10 * i,
                 "time": 0.01 * (i + 1), "residual": 1e-5, "disp_change": 1e-8, "kinetic_energy": 1e-9,
                 "internal_energy": 10.0, "ke_ie_ratio": 1e-10, "wall_s": 2.0, "dt": 1e-7},
                {"u": u,
                 "contact": {"tf": {"fn": fn, "pressure": pressure, "gap": np.zeros(slave.size)},
                             "tm": {"fn": fn_tm, "pressure": np.zeros(tm_slave.size), "gap": np.zeros(tm_slave.size)},
                             "ft": {"fn": np.full(g["fem_slave"].size, 1e3),
                                    "pressure": np.full(g["fem_slave"].size, 99.0),
                                    "gap": np.zeros(g["fem_slave"].size)}},
                 "ligament_force": np.ones((4, 3)), "kinematics": np.array([20.0, 0.1 * m, 0.0, 0.0, 0.0, -0.5]),
                 "attachment_force": np.zeros(3)},
                {"v": np.zeros((n, 3))},
            )
    return path


def _paper_fe_run(path, moments=None):
    """A run whose compartment loading is the paper's FE column of Table 5 (at the given moments)."""
    t = load_table5()
    keep = np.ones(31, bool) if moments is None else np.isin(t["moment_Nm"], moments)
    return _write_run(path, t["moment_Nm"][keep], t["medial_force_fe"][keep], t["lateral_force_fe"][keep],
                      t["medial_pressure_fe"][keep], t["lateral_pressure_fe"][keep])


def test_compartment_sums_exact(tmp_path):
    moments = np.array([-5.0, 0.0, 5.0])
    medial, lateral = np.array([50.0, 150.0, 300.0]), np.array([320.0, 210.0, 70.0])
    p_med, p_lat = np.array([0.4, 1.0, 2.5]), np.array([3.0, 1.5, 0.2])
    plane_f, plane_p = np.array([4.0, 14.0, 0.0]), np.array([0.1, 7.0, 0.0])
    path = _write_run(tmp_path / "run.h5", moments, medial, lateral, p_med, p_lat, plane_f, plane_p)
    with RunFile(path) as run:
        c = compartment_curves(run)
    np.testing.assert_array_equal(c.moment_Nm, moments)
    np.testing.assert_allclose(c.medial_force, medial + plane_f / 2, rtol=1e-13)
    np.testing.assert_allclose(c.lateral_force, lateral + plane_f / 2, rtol=1e-13)
    # the plane nodes' 7 MPa at 0 N m is the peak of both compartments
    np.testing.assert_allclose(c.medial_peak_pressure, [0.4, 7.0, 2.5], rtol=1e-13)
    np.testing.assert_allclose(c.lateral_peak_pressure, [3.0, 7.0, 0.2], rtol=1e-13)
    total = medial + lateral + plane_f
    np.testing.assert_allclose(c.medial_share, 100 * (medial + plane_f / 2) / total, rtol=1e-13)
    np.testing.assert_allclose(c.medial_force_norm, c.medial_force / c.medial_force.max())
    np.testing.assert_allclose(c.lateral_peak_pressure_norm, [3.0 / 7.0, 1.0, 0.2 / 7.0])
    np.testing.assert_array_equal(c.axial_N, 374.0)
    with pytest.raises(ValueError):
        c.medial_force[0] = 1.0  # read-only


def test_lift_off_interpolation():
    m = np.arange(-6.0, 7.0)
    lateral = np.clip(np.where(m <= 0, 100.0, 100.0 - 20.0 * m), 0.0, None)  # 20 N at 4, 0 at 5
    medial = np.full_like(m, 50.0)
    # threshold 1 % of 500 N = 5 N: g = 15 at 4 N m, -5 at 5 N m -> 4 + 15 / 20
    assert lift_off_moment(m, lateral, 500.0, side="varus") == pytest.approx(4.75)
    assert lift_off_moment(m, lateral, np.full_like(m, 500.0)) == pytest.approx(4.75)
    assert lift_off_moment(m, lateral, 500.0, side="valgus") is None
    assert lift_off_moment(m, medial, 500.0) is None
    # 80 N at 0 N m, 0 N at -1 N m: g = 75, -5 -> 75 / 80
    assert lift_off_moment(m, np.where(m < 0, 0.0, 80.0), 500.0, side="valgus") == pytest.approx(0.9375)
    assert lift_off_moment(m, np.where(m <= 0, 0.0, 80.0), 500.0, side="valgus") == 0.0  # lifted off at 0 N m
    t = table5_curves("exp")
    assert lift_off_moment(t.moment_Nm, t.lateral_force, 374.0, side="varus") == pytest.approx(9.0 + (6 - 3.74) / 6)


def test_compare_matches_by_moment():
    fe = table5_curves("fe")
    extra = CompartmentCurves(
        moment_Nm=np.append(fe.moment_Nm, 20.0), axial_N=np.append(fe.axial_N, 374.0),
        medial_force=np.append(fe.medial_force, 1e6), lateral_force=np.append(fe.lateral_force, 0.0),
        medial_peak_pressure=np.append(fe.medial_peak_pressure, 1e3),
        lateral_peak_pressure=np.append(fe.lateral_peak_pressure, 0.0), medial_share=np.append(fe.medial_share, 100.0),
    )
    rows = compare_with_table5(extra.select(np.arange(32)[::-1]))  # order and the extra 20 N m state do not matter
    assert all(r.rmse == pytest.approx(r.paper_rmse, abs=1e-12) for r in rows)
    coarse = fe.select(np.array([0, 15, 30]))
    with pytest.raises(ValueError, match="'14', '13'"):
        compare_with_table5(coarse)
    rows = compare_with_table5(coarse, require_all=False)
    assert rows[0].moments == (15.0, 0.0, -15.0)
    assert all(r.rmse == r.paper_rmse for r in rows)
    exp = table5_curves("exp").select(np.array([0, 15, 30]))
    assert all(r.rmse == 0.0 and r.paper_rmse > 0.0 for r in compare_with_table5(exp, require_all=False))


def _assert_png(path, min_width=300):
    img = imread(path)
    assert img.shape[1] >= min_width and img.shape[0] >= 200
    assert float(np.std(img[..., :3])) > 0.01  # not a blank image
    return img


def test_pressure_maps_render(tmp_path):
    path = _paper_fe_run(tmp_path / "run.h5", [15.0, 0.0, -15.0])
    with RunFile(path) as run:
        out = pressure_maps(run, [0, 1, 2], tmp_path / "maps" / "fig10.png", panel_size=(300, 320))
    img = _assert_png(out)
    assert img.shape[:2] == (320, 900)


def test_report_full_sweep(tmp_path):
    path = _paper_fe_run(tmp_path / "run.h5")
    report = make_report(path, tmp_path / "out")
    text = report.read_text()
    for png in ("fig10_pressure_maps.png", "fig11_normalised.png", "fig12_share.png", "fig13_knee.png"):
        _assert_png(tmp_path / "out" / png)
        assert png in text
    assert "Compared at all 31 Table 5 moments" in text
    # the run is the paper's FE model, so tiknee's columns equal the paper's: 7.56 % twice on the normalised medial
    # force row
    row = next(line for line in text.splitlines() if line.startswith("| force | medial | normalised"))
    assert row.count("7.56") == 2
    assert "holds for tiknee over the 31 compared moments" in text
    assert "9.35 N m" in text and "11.85 N m" in text  # static estimate; the FE run's varus lift-off
    assert "tiknee 54.8 %" in text and "paper FE 55 %" in text and "cadaver 43 %" in text
    assert "62.0 s" in text  # total wall time, 31 x 2 s
    assert text.count("| M") >= 31  # one row per state (names M+15 .. M-15)


def test_report_coarse_run_from_command_line(tmp_path):
    path = _paper_fe_run(tmp_path / "run.h5", [15.0, 0.0, -15.0])
    out = tmp_path / "coarse"
    proc = subprocess.run([sys.executable, "-m", "tiknee.post.report", str(path), "--out", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    text = (out / "report.md").read_text()
    assert "Compared at the 3 of 31 Table 5 moments with a state: 15, 0, -15 N m" in text
    for png in ("fig10_pressure_maps.png", "fig11_normalised.png", "fig12_share.png", "fig13_knee.png"):
        _assert_png(out / png)


def test_post_and_io_do_not_import_taichi():
    code = ("import tiknee.post, tiknee.io, sys; tiknee.post.make_report; "
            "assert 'taichi' not in sys.modules, 'taichi imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
