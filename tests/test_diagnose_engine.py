"""The diagnosis engine's parts without the knee solver: the virtual sensor on a run file of known
pressures, the mechanisms' off values, the fit, the held-out test, and the decision on an analytic
stand-in for the simulator (the hidden-effect tests on the real simulator are in
``test_diagnose_hidden.py``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from helpers import process_alive
from tiknee.diagnose import NoiseModel
from tiknee.diagnose.engine import LEVEL_CAUSE, diagnose
from tiknee.diagnose.evaluate import scenario_hash
from tiknee.diagnose.fit import Problem, _covariance, fit, heldout_test, profile_interval
from tiknee.diagnose.mechanisms import CATALOGUE, apply, off_values, select
from tiknee.diagnose.sensor import SensorData, VirtualSensor, sensor_curves
from tiknee.io import RunFile, RunWriter
from tiknee.knee.scenario import SweepScenario
from tiknee.post.compartments import compartment_curves

SCENARIO = SweepScenario(element_size=3.0, moments_nm=(0.0, 4.0, -4.0))
H = 0.5  # mm: node spacing of the synthetic contact patches


def _patch_nodes():
    """Nodes on a 0.5 mm grid inside each compartment's footprint ellipse (the scenario's geometry)."""
    pts = []
    for comp in (SCENARIO.geometry.medial, SCENARIO.geometry.lateral):
        a, b = comp.plateau_a, comp.plateau_b
        x, y = np.meshgrid(np.arange(-a, a + 1e-9, H), np.arange(-b, b + 1e-9, H), indexing="ij")
        inside = (x / a) ** 2 + (y / b) ** 2 <= 1.0
        pts.append(np.column_stack([comp.cx + x[inside], comp.centre_y + y[inside], np.full(inside.sum(), 2.5)]))
    return np.vstack(pts)


def write_patch_run(path, pressures):
    """A run file whose tibial contact pass holds the given nodal pressures (MPa), one array per state."""
    nodes = _patch_nodes()
    n = len(nodes)
    area = np.full(n, H * H)
    cells = np.array([[0, 1, 2, 3, 4, 5, 6, 7]])
    quads = {"top": np.array([[0, 1, 2, 3]]), "femur": np.array([[4, 5, 6, 7]])}
    with RunWriter.create(path, mesh_nodes=nodes, parts={"tibial_cartilage": ("hexahedron", cells)}, surfaces=quads,
                          model_attrs={"knee_centre": [0.0, -2.0, 2.75], "medial_axis": [1.0, 0.0, 0.0],
                                       "anterior_axis": [0.0, 1.0, 0.0], "proximal_axis": [0.0, 0.0, 1.0]},
                          scenario_name=SCENARIO.name, scenario=SCENARIO.as_dict(),
                          contact_passes={"tibia_femur": {"slave_nodes": np.arange(n), "slave_area": area,
                                                          "slave_surface": "top", "master_surface": "femur",
                                                          "tibial": True}},
                          planned_states=len(pressures)) as w:
        for i, p in enumerate(pressures):
            attrs = {"name": f"state {i}", "moment_Nm": SCENARIO.moments_nm[i], "axial_N": 374.0, "n_steps": 1,
                     "time": 0.0, "residual": 0.0, "disp_change": 0.0, "kinetic_energy": 0.0, "internal_energy": 0.0,
                     "ke_ie_ratio": 0.0, "wall_s": 0.0, "dt": 1e-6}
            w.write_state(i, attrs, {"u": np.zeros((n, 3)),
                                     "contact": {"tibia_femur": {"fn": p * area, "pressure": p, "gap": np.zeros(n)}}})
    return nodes


@pytest.fixture(scope="module")
def patch(tmp_path_factory):
    path = tmp_path_factory.mktemp("sensor") / "run.h5"
    nodes = _patch_nodes()
    r = np.hypot(nodes[:, 0] - np.sign(nodes[:, 0]) * 20.0, nodes[:, 1] + 2.0)
    uniform = np.full(len(nodes), 1.0)
    hertz = 3.0 * np.sqrt(np.clip(1.0 - (r / 8.0) ** 2, 0.0, None))  # a 8 mm Hertzian patch, 3 MPa peak
    spike = np.where(r < 0.3, 4.0, 0.5)  # one node at 4 MPa on a 0.5 MPa floor
    write_patch_run(path, [uniform, hertz, spike])
    return path, nodes


def test_the_ideal_sensor_records_the_model_curves_bit_for_bit(patch):
    with RunFile(patch[0]) as run:
        a, b = compartment_curves(run), sensor_curves(run, VirtualSensor())
    for c in ("medial_force", "lateral_force", "medial_peak_pressure", "lateral_peak_pressure", "medial_share"):
        assert np.array_equal(getattr(a, c), getattr(b, c)), c


def test_an_uncovered_rim_loses_the_load_on_it(patch):
    """Uniform 1 MPa: the recorded force is the area of the footprint less a rim band u wide,
    pi (a - u)(b - u) mm^2, plus the band of one node spacing h outside the edge that counts in
    proportion (on average half: pi (a - u + h/2)(b - u + h/2)), to the grid's discretisation
    (0.5 mm grid: the node count of an ellipse of semi-axes about 14 mm is within 2 % of its area)."""
    with RunFile(patch[0]) as run:
        data = SensorData(run)
    g = SCENARIO.geometry
    for u in (2.0, 5.0):
        rec = data.record(VirtualSensor(uncovered=u))
        for side, comp in (("medial", g.medial), ("lateral", g.lateral)):
            expected = math.pi * (comp.plateau_a - u + H / 2) * (comp.plateau_b - u + H / 2)
            assert rec[f"{side}_force"][0] == pytest.approx(expected, rel=0.02), (side, u)
            assert rec[f"{side}_peak_pressure"][0] == 1.0
    # a Hertzian patch of 8 mm at the centre lies inside a 5 mm rim band: nothing lost
    full = data.record(VirtualSensor())
    rec = data.record(VirtualSensor(uncovered=5.0))
    assert rec["medial_force"][1] == pytest.approx(full["medial_force"][1], rel=1e-12)


def test_an_offset_sheet_loses_one_side_of_each_compartment(patch):
    """Shifted 3 mm medially, the sense ellipses leave a crescent of each footprint uncovered:
    uniform pressure, the lost area is the footprint outside its shifted copy."""
    with RunFile(patch[0]) as run:
        data = SensorData(run)
    rec = data.record(VirtualSensor(offset_ml=3.0))
    g = SCENARIO.geometry
    for side, comp in (("medial", g.medial), ("lateral", g.lateral)):
        x, y = np.meshgrid(np.linspace(-comp.plateau_a, comp.plateau_a, 801),
                           np.linspace(-comp.plateau_b, comp.plateau_b, 801), indexing="ij")
        inside = (x / comp.plateau_a) ** 2 + (y / comp.plateau_b) ** 2 <= 1
        a, b = comp.plateau_a + H / 2, comp.plateau_b + H / 2  # the edge's half-spacing band, as above
        shifted = ((x - 3.0) / a) ** 2 + (y / b) ** 2 <= 1
        cell = (2 * comp.plateau_a / 800) * (2 * comp.plateau_b / 800)
        assert rec[f"{side}_force"][0] == pytest.approx(np.sum(inside & shifted) * cell, rel=0.02)


def test_sensel_averaging_threshold_and_saturation(patch):
    with RunFile(patch[0]) as run:
        data = SensorData(run)
    avg = data.record(VirtualSensor(sensel=2.0))
    assert avg["medial_peak_pressure"][0] == pytest.approx(1.0, rel=1e-12)  # a uniform field is its own mean
    # the spike: one 4 MPa node among 0.5 MPa ones; a 2 mm sensel holds 5 x 5 nodes of the 0.5 mm grid
    assert avg["medial_peak_pressure"][2] == pytest.approx((4.0 + 24 * 0.5) / 25, rel=1e-9)
    # threshold above the floor: only the spike's neighbourhood reads, so the force is that of
    # the nodes whose sensel mean reaches it
    thr = data.record(VirtualSensor(sensel=2.0, threshold=0.6))
    assert 0 < thr["medial_force"][2] < 25 * 1.0 * H * H * 4.0
    sat = data.record(VirtualSensor(saturation=2.0))
    assert sat["medial_peak_pressure"][1] == 2.0
    assert sat["medial_force"][1] < avg["medial_force"][1]


def test_a_pad_gain_scales_its_readings_before_the_threshold_and_saturation(patch):
    """Gains 0.8 medial, 1.25 lateral: each pad's force and peak scale by its own gain; the
    threshold and the saturation act on the reading (a 0.45 MPa threshold passes the lateral
    0.5 MPa floor read as 0.625 but stops the medial one read as 0.4)."""
    with RunFile(patch[0]) as run:
        data = SensorData(run)
    full = data.record(VirtualSensor())
    rec = data.record(VirtualSensor(medial_gain=0.8, lateral_gain=1.25))
    for side, g in (("medial", 0.8), ("lateral", 1.25)):
        assert rec[f"{side}_force"] == pytest.approx(g * full[f"{side}_force"], rel=1e-12)
        assert rec[f"{side}_peak_pressure"] == pytest.approx(g * full[f"{side}_peak_pressure"], rel=1e-12)
    thr = data.record(VirtualSensor(medial_gain=0.8, lateral_gain=1.25, threshold=0.45))
    assert thr["lateral_force"][2] == pytest.approx(1.25 * full["lateral_force"][2], rel=1e-12)
    assert 0 < thr["medial_force"][2] < 0.1 * full["medial_force"][2]  # the spike's nodes alone
    sat = data.record(VirtualSensor(lateral_gain=1.25, saturation=3.0))
    assert sat["lateral_peak_pressure"][1] == 3.0  # the 3 MPa Hertz peak reads 3.75, clipped
    assert sat["medial_peak_pressure"][1] == pytest.approx(full["medial_peak_pressure"][1], rel=1e-12)
    with pytest.raises(ValueError, match="VirtualSensor.medial_gain = 0"):
        VirtualSensor(medial_gain=0.0)


def test_every_mechanism_is_off_at_the_baseline():
    """At its off values a mechanism changes nothing: the same scenario (the same cache key, so
    the same sweep) and the ideal sensor."""
    base = SCENARIO
    for m in CATALOGUE.values():
        sc, sensor = apply(base, [m], off_values([m], base))
        assert sc == base and scenario_hash(sc) == scenario_hash(base), m.name
        assert sensor == VirtualSensor(), m.name
    # and away from them, each re-simulating mechanism is a different scenario
    for m in CATALOGUE.values():
        if m.resimulate:
            vals = {k: 0.5 * (p.low + p.off(base)) + 0.1 for k, p in zip(m.names, m.parameters)}
            assert scenario_hash(apply(base, [m], vals)[0]) != scenario_hash(base), m.name


def test_a_medial_load_line_is_a_varus_moment():
    from tiknee.conventions import NM_TO_NMM, PROXIMAL_AXIS, varus_moment_vector

    d, f = 4.0, 374.0
    moment = np.cross(d * np.array([1.0, 0.0, 0.0]), f * PROXIMAL_AXIS)
    assert np.allclose(moment, varus_moment_vector(f * d / NM_TO_NMM * NM_TO_NMM))


@pytest.mark.parametrize("names, message", [
    ("sensor,nonsense", "no mechanism 'nonsense'"),
    (",", "no name"),
])
def test_candidate_names_are_checked(names, message):
    with pytest.raises(ValueError, match=message):
        select(names, SCENARIO)


def test_a_prior_range_must_hold_the_off_value():
    geo = dataclasses.replace(SCENARIO.geometry,
                              lateral=dataclasses.replace(SCENARIO.geometry.lateral, tibial_radius=35.0))
    base = dataclasses.replace(SCENARIO, geometry=geo)  # 1000 / 35 = 28.6 1/m, above the prior's 25
    with pytest.raises(ValueError, match="excludes its off value 28.57"):
        select("plateau_shape", base)


def test_the_heldout_test_tells_a_better_prediction_from_an_equal_one():
    """Rows y = truth + noise: the truth against a prediction 2 sigma off is a significant gain;
    two predictions equally off (by +- 1 sigma, alternating) are not."""
    noise = NoiseModel(force_rel=0.0, force_abs=1.0)
    n = 24
    truth = np.linspace(50.0, 150.0, n)
    y = truth + np.random.default_rng(3).normal(0.0, 1.0, n)
    prob = Problem(y, ["medial_force"] * n, np.arange(float(n)), np.arange(n) % 2, noise)
    gain, p = heldout_test(prob, truth + 2.0, truth)
    assert gain > 0 and p < 0.01
    alt = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    gain, p = heldout_test(prob, truth + alt, truth - alt)
    assert p > 0.05
    assert heldout_test(prob, truth, truth) == (0.0, 1.0)


def _analytic_problem(truth, seed, n_states=9):
    """Rows of two curves over states: y = a + b x + c x^2 (the 'simulator'), noise 2 %."""
    x = np.linspace(-1.0, 1.0, n_states)
    noise = NoiseModel(force_rel=0.02, force_abs=0.5)
    m = _analytic(np.asarray(truth), x)
    y = m + np.random.default_rng(seed).normal(0.0, noise.sigma("medial_force", m))
    curve = ["medial_force"] * len(y)
    return Problem(y, curve, np.concatenate([x, x]), np.tile(np.arange(n_states) % 2, 2), noise), x


def _analytic(theta, x):
    a, b = theta
    return np.concatenate([100.0 + 40.0 * a * x + 10.0 * b * x ** 2, 80.0 - 30.0 * a * x + 5.0 * np.exp(b) * x])


def test_the_fit_recovers_an_analytic_model_within_its_uncertainty():
    """Levenberg-Marquardt with secant updates on a nonlinear model of two parameters: every
    evaluation counted; the truth within 3 standard errors for each of five seeds."""
    for seed in range(5):
        truth = (0.7, 1.3)
        prob, x = _analytic_problem(truth, seed)
        calls = []

        def model(thetas):
            calls.append(len(thetas))
            return [_analytic(np.asarray(t), x) for t in thetas]

        f = fit(prob, model, [0.0, 0.0], [-2.0, -2.0], [2.0, 2.0], [False, False], max_evals=12)
        assert f.evaluations == sum(calls) - 0 and f.evaluations <= 15
        assert np.all(np.abs(f.theta - truth) <= 3 * f.se), (seed, f.theta, f.se)
        assert f.chi2 < 2.0 * len(prob.y)


def _fit_at(prob, model, theta, low, high):
    """A fit at ``theta`` with its Jacobian by differences, as the engine leaves its chosen model."""
    from tiknee.diagnose.fit import Fit

    theta = np.asarray(theta, float)
    m = model([theta])[0]
    J = np.empty((len(m), len(theta)))
    for i in range(len(theta)):
        t = theta.copy()
        t[i] += 1e-6 * (high[i] - low[i])
        J[:, i] = (model([t])[0] - m) / (t[i] - theta[i])
    se, corr = _covariance(prob, m, J)
    return Fit(("a", "b"), theta, m, J, prob.chi2(m), se, corr, 0)


def test_the_profile_interval_of_a_linear_model_is_the_linearised_one_and_stops_at_the_prior():
    """A model linear in its two correlated parameters, the noise of fixed size: chi^2 is
    quadratic, so each end lies at value +- sqrt(chi^2_1(0.95)) se (1.95996 se), to the
    bisection's resolution (the scan's step over 256); with a prior bound inside that, the end
    is the bound."""
    x = np.linspace(-1.0, 1.0, 7)
    A = np.column_stack([np.concatenate([1.0 + x, 2.0 - x]), np.concatenate([x, x ** 2])]) * 30.0
    noise = NoiseModel(force_rel=0.0, force_abs=3.0)
    y = A @ np.array([0.4, -0.2]) + np.random.default_rng(3).normal(0.0, 3.0, 14)
    prob = Problem(y, ["medial_force"] * 14, np.concatenate([x, x]), np.tile(np.arange(7) % 2, 2), noise)

    def model(thetas):
        return [A @ np.asarray(t, float) for t in thetas]

    theta = np.linalg.lstsq(A, y, rcond=None)[0]
    low, high = np.array([-1.0, -1.0]), np.array([1.5, 1.5])
    f = _fit_at(prob, model, theta, low, high)
    assert abs(f.corr[0, 1]) > 0.3  # the other parameter's refit matters
    z = math.sqrt(3.841458820694124)
    assert np.all(theta - 1.5 * z * f.se > low) and np.all(theta + 1.5 * z * f.se < high)
    ci = profile_interval(prob, model, f, low, high)
    step = np.column_stack([theta - low, high - theta]) / 32 / 256
    assert np.all(np.abs(ci - np.column_stack([theta - z * f.se, theta + z * f.se])) <= step + 1e-9)
    high_near = np.array([theta[0] + 0.5 * z * f.se[0], 1.5])
    ci = profile_interval(prob, model, f, low, high_near)
    assert ci[0, 1] == high_near[0]
    assert abs(ci[0, 0] - (theta[0] - z * f.se[0])) <= step[0, 0] + 1e-9


def test_the_profile_interval_follows_a_curved_chi2_where_the_linearised_one_does_not():
    """A factor a whose effect saturates (force ~ a / (0.1 + a), pressure ~ a / (0.5 + a)) and a
    slope b, 5 % noise, eight seeds: each end of the profile interval lies within 0.2 % of the
    interval's width of the exact profile's end (the other parameter minimised by
    ``scipy.optimize.least_squares``, the crossing by a root finder; measured 0.023 %, about
    the resolution of 32 scan points and 8 bisections; 0.6 % when the refit's step left out
    sigma's slope). The linearised interval misses by more than 8 % of the width at some end
    (10.4 %): the case is curved enough to tell the two apart."""
    from scipy.optimize import brentq, least_squares

    x = np.linspace(-1.0, 1.0, 9)
    curve = ["medial_force"] * 9 + ["medial_peak_pressure"] * 9
    noise = NoiseModel(force_rel=0.05, force_abs=2.0, pressure_rel=0.05, pressure_abs=0.05)
    low, high = np.array([0.25, -2.0]), np.array([2.5, 2.0])

    def curves(t):
        a, b = t
        return np.concatenate([200.0 * (1.0 + 0.4 * x) * a / (0.1 + a) + 20.0 * b * x,
                               2.0 * a / (0.5 + a) * (1.0 + 0.2 * x) + 0.1 * b * x * x])

    def model(thetas):
        return [curves(np.asarray(t, float)) for t in thetas]

    q = 3.841458820694124
    worst_profile, worst_linear = 0.0, 0.0
    for seed in range(8):
        m = curves((1.7, 0.5))
        y = m + np.random.default_rng(seed).normal(0.0, [float(noise.sigma(c, v)) for c, v in zip(curve, m)])
        prob = Problem(y, curve, np.concatenate([x, x]), np.tile(np.arange(9) % 2, 2), noise)
        best = least_squares(lambda t: prob.z(curves(t)), [1.0, 0.0], bounds=(low, high), xtol=1e-12).x
        f = _fit_at(prob, model, best, low, high)
        ci = profile_interval(prob, model, f, low, high)
        for i in range(2):
            j = 1 - i

            def prof(v):
                def at(z):
                    t = np.empty(2)
                    t[i], t[j] = v, z[0]
                    return t
                r = least_squares(lambda z: prob.z(curves(at(z))), [best[j]], bounds=([low[j]], [high[j]]),
                                  xtol=1e-12)
                return prob.chi2(curves(at(r.x))) - f.chi2 - q

            exact = [brentq(prof, low[i], best[i]) if prof(low[i]) > 0 else low[i],
                     brentq(prof, best[i], high[i]) if prof(high[i]) > 0 else high[i]]
            width = exact[1] - exact[0]
            lin = [best[i] - math.sqrt(q) * f.se[i], best[i] + math.sqrt(q) * f.se[i]]
            worst_profile = max(worst_profile, *(abs(ci[i][e] - exact[e]) / width for e in (0, 1)))
            worst_linear = max(worst_linear, *(abs(lin[e] - exact[e]) / width for e in (0, 1)))
    assert worst_profile < 0.002, worst_profile
    assert worst_linear > 0.08, worst_linear


class AnalyticEvaluator:
    """A stand-in for the simulator: 'sweeps' are closed-form curves of the scenario's load line
    and cartilage factors, so the engine's decision logic runs in milliseconds."""

    workers = 1
    sweeps_run = 0

    def ensure(self, scenarios):
        return [""] * len(scenarios)

    def curves(self, scenario, sensor):
        m = np.asarray(scenario.moments_nm, float)
        shift = scenario.axial_n * scenario.load_offset_ml / 1000.0  # N m
        mats = scenario.model.materials
        med = np.clip(180.0 + 22.0 * (m + shift), 0.0, None) * (1.0 - 0.02 * sensor.uncovered)
        lat = np.clip(170.0 - 22.0 * (m + shift), 0.0, None) * (1.0 - 0.02 * sensor.uncovered)
        gm, gl = sensor.medial_gain, sensor.lateral_gain
        return {"moment_Nm": m, "axial_N": np.full(m.shape, 374.0), "medial_force": gm * med,
                "lateral_force": gl * lat,
                "medial_peak_pressure": gm * 2.0 * mats.medial_tibial_cartilage_factor ** 0.5 * (0.5 + med / 360.0),
                "lateral_peak_pressure": gl * 2.0 * mats.lateral_tibial_cartilage_factor ** 0.5 * (0.5 + lat / 340.0)}


class WithMaps(AnalyticEvaluator):
    """The stand-in with the pressure maps of a run file (the report's map figure)."""

    def __init__(self, run_path):
        self.run_path = run_path

    def sensor_data(self, scenario):
        with RunFile(self.run_path) as run:
            return SensorData(run)


ANALYTIC_BASE = SweepScenario(element_size=3.0, moments_nm=tuple(float(m) for m in range(0, 9, 2)) +
                              tuple(-float(m) for m in range(2, 9, 2)))
"""The analytic decision tests' baseline: states 0, +-2, ..., +-8 N m."""
ANALYTIC_NOISE = NoiseModel(force_rel=0.05, force_abs=2.0, pressure_rel=0.05, pressure_abs=0.05)


def _soft_medial_cartilage(base):
    """``base`` with its medial tibial cartilage at half the modulus (the forward-selection tests)."""
    mats = dataclasses.replace(base.model.materials, medial_tibial_cartilage_factor=0.5)
    return dataclasses.replace(base, model=dataclasses.replace(base.model, materials=mats))


def _measured_of(curves, seed, noise, bump=None):
    from tiknee.diagnose.measured import MeasuredData

    rng = np.random.default_rng(seed)
    vals = {c: np.clip(curves[c] + rng.normal(0.0, noise.sigma(c, curves[c])), 0.0, None)
            for c in ("medial_force", "lateral_force", "medial_peak_pressure", "lateral_peak_pressure")}
    if bump is not None:
        vals = bump(curves["moment_Nm"], vals)
    return MeasuredData("synthetic", np.asarray(curves["moment_Nm"], float), vals)


@pytest.mark.parametrize("case", ["null", "load_line", "outside"])
def test_the_decision_on_an_analytic_simulator(case):
    base, noise = ANALYTIC_BASE, ANALYTIC_NOISE
    ev = AnalyticEvaluator()
    mechs = select("sensor,load_line,cartilage_modulus", base)
    truth = dataclasses.replace(base, load_offset_ml=-4.37) if case == "load_line" else base
    bump = None
    if case == "outside":  # a lateral peak pressure that rises with the valgus moment: no entry makes that
        def bump(m, vals):
            rise = 1.0 + 0.12 * np.clip(-m, 0, None)
            return {**vals, "lateral_peak_pressure": vals["lateral_peak_pressure"] * rise}
    measured = _measured_of(ev.curves(truth, VirtualSensor()), 7, noise, bump)
    prob = Problem.from_measured(measured, noise)
    res = diagnose(prob, base, mechs, ev)
    if case == "null":
        assert res["verdict"] == "no discrepancy beyond noise"
    elif case == "load_line":
        assert res["verdict"] == "explained" and res["chosen"] == ["load_line"]
        assert res["final"].fit.theta[0] == pytest.approx(-4.37, rel=0.2)
    else:
        assert res["verdict"] in ("unexplained", "partly explained")


def test_an_explained_measurement_model_reports_profile_intervals_and_a_resimulated_one_does_not():
    """A medial pad reading 20 % low and a lateral one 15 % high, on the analytic stand-in: the
    calibration is named, its intervals are the profile likelihood's, cover the truth and, the
    readings being linear in the gains, lie within a tenth of their width of value +- 1.96 se
    (the noise's dependence on the value bends chi^2 a little). A load line named instead keeps
    value +- 1.96 se."""
    from tiknee.diagnose.engine import summary

    base, noise, ev = ANALYTIC_BASE, ANALYTIC_NOISE, AnalyticEvaluator()
    mechs = select("sensor_calibration,load_line,cartilage_modulus", base)
    measured = _measured_of(ev.curves(base, VirtualSensor(medial_gain=0.8, lateral_gain=1.15)), 11, noise)
    prob = Problem.from_measured(measured, noise)
    s = summary(diagnose(prob, base, mechs, ev), prob, base)
    assert s["verdict"] == "explained" and s["chosen"] == ["sensor_calibration"]
    for p, truth in zip(s["final"]["parameters"], (0.8, 1.15)):
        lo, hi = p["ci95"]
        assert p["interval"] == "profile likelihood" and lo < truth < hi
        assert abs(lo - (p["value"] - 1.96 * p["se"])) < 0.1 * (hi - lo)
        assert abs(hi - (p["value"] + 1.96 * p["se"])) < 0.1 * (hi - lo)
    truth = dataclasses.replace(base, load_offset_ml=-4.37)
    prob = Problem.from_measured(_measured_of(ev.curves(truth, VirtualSensor()), 7, noise), noise)
    s = summary(diagnose(prob, base, mechs, ev), prob, base)
    assert s["verdict"] == "explained" and s["chosen"] == ["load_line"]
    assert s["final"]["parameters"][0]["interval"].startswith("linearised")


def test_a_joint_fit_starts_its_measurement_parameters_from_a_grid():
    """A pair's joint fit (forward selection) starts from its members' own optima; a measurement
    member's optimum found with the other mechanism absent can be far off. On the analytic
    stand-in (load line at -4.37 mm, pads reading 20 % low and 15 % high), a start with the
    gains at the far ends of their prior (1.4, 0.6) and a budget of one sweep: the fit must still
    end at the gains within 5 %, which it can only do from the best point of the grid over their
    prior (three trust-region steps of 30 % would be needed from the given start)."""
    from tiknee.diagnose.engine import Model, _candidate, sensitivities

    base, noise, ev = ANALYTIC_BASE, ANALYTIC_NOISE, AnalyticEvaluator()
    mechs = select("load_line,sensor_calibration", base)
    truth = dataclasses.replace(base, load_offset_ml=-4.37)
    measured = _measured_of(ev.curves(truth, VirtualSensor(medial_gain=0.8, lateral_gain=1.15)), 3, noise)
    prob = Problem.from_measured(measured, noise)
    model = Model(prob, base, ev)
    m0, cols = sensitivities(model, mechs, base)
    J0 = np.column_stack([cols[k] for k in ("load_line.offset_ml", "sensor_calibration.medial_gain",
                                            "sensor_calibration.lateral_gain")])
    pair = _candidate(prob, model, mechs, base, m0, cols, True, 1, start=(np.array([-4.0, 1.4, 0.6]), J0))
    theta = dict(zip(pair.fit.keys, pair.fit.theta))
    assert theta["sensor_calibration.medial_gain"] == pytest.approx(0.8, rel=0.05), theta
    assert theta["sensor_calibration.lateral_gain"] == pytest.approx(1.15, rel=0.05), theta
    assert pair.fit.history[0][0][0] == -4.0  # the re-simulating parameter's start as given
    assert pair.fit.history[0][1] < prob.chi2(model(mechs, pair.fit.keys, [np.array([-4.0, 1.4, 0.6])])[0])


def test_refine_counts_the_resimulating_candidates_only():
    """``refine=1`` fits the best re-simulating candidate of the screening in earnest, whatever the
    measurement-only ones (always fitted, at no sweep) rank: with pads that read 20 % low and
    15 % high over a load line at -4.37 mm, the calibration screens first, and the load line
    must still be fitted, not left at its linearised value; the cartilage stays linearised."""
    base, noise, ev = ANALYTIC_BASE, ANALYTIC_NOISE, AnalyticEvaluator()
    mechs = select("sensor,sensor_calibration,load_line,cartilage_modulus", base)
    truth = dataclasses.replace(base, load_offset_ml=-4.37)
    measured = _measured_of(ev.curves(truth, VirtualSensor(medial_gain=0.8, lateral_gain=1.15)), 5, noise)
    res = diagnose(Problem.from_measured(measured, noise), base, mechs, ev, refine=1)
    assert not res["candidates"][0].mechanisms[0].resimulate  # the candidates in screening order
    refined = {c.name: c.refined for c in res["candidates"]}
    assert refined == {"sensor": True, "sensor_calibration": True, "load_line": True, "cartilage_modulus": False}


def _lateral_rise(m, vals):
    """An effect outside the catalogue: the lateral peak pressure rises 12 % per N m of valgus."""
    return {**vals, "lateral_peak_pressure": vals["lateral_peak_pressure"] * (1.0 + 0.12 * np.clip(-m, 0, None))}


def test_a_free_fit_reaches_the_least_chi2_under_a_misfit():
    """A calibration (medial pad 20 % low, lateral 15 % high) under a lateral pressure that
    rises with valgus, which no gain can make (chi^2 440-460 on 36 values). Started on its
    grid's point (0.8, 1.4), the lateral gain at its bound, the fit must end at the least chi^2
    that an independent bounded optimiser finds (scipy's L-BFGS-B from five starts), not on the
    start: weights merely re-taken at the prediction, without sigma's slope, stopped there."""
    from scipy.optimize import minimize

    from tiknee.diagnose.engine import Model, _ranges

    base, noise, ev = ANALYTIC_BASE, ANALYTIC_NOISE, AnalyticEvaluator()
    mechs = select("sensor_calibration", base)
    keys, _, low, high, cheap = _ranges(mechs, base)
    for seed in range(3):
        measured = _measured_of(ev.curves(base, VirtualSensor(medial_gain=0.8, lateral_gain=1.15)), seed, noise,
                                _lateral_rise)
        prob = Problem.from_measured(measured, noise)
        model = Model(prob, base, ev).bound(mechs, keys)
        f = fit(prob, model, [0.8, 1.4], low, high, cheap, keys=keys)
        refs = [minimize(lambda t: prob.chi2(model([t])[0]), x0, method="L-BFGS-B", bounds=list(zip(low, high)),
                         options={"ftol": 1e-14, "gtol": 1e-10}) for x0 in ([0.8, 1.4], [0.7, 1.0], [1.0, 1.2],
                                                                              [0.65, 1.35], [1.3, 0.7])]
        ref = min(refs, key=lambda r: r.fun)
        assert f.chi2 <= ref.fun + 1e-4 and np.all(np.abs(f.theta - ref.x) <= 1e-3), (seed, f.theta, ref.x)
        assert abs(f.theta[0] - 0.8) > 1e-3, seed  # it moved off the start


def test_a_partly_explained_measurement_model_keeps_the_linearised_intervals():
    """The same data with a load line among the candidates: where the calibration is named but
    misfits ("partly explained"), its intervals are value +- 1.96 se, not the profile's (under a
    model that fails its own test a chi^2 interval is no confidence interval)."""
    from tiknee.diagnose.engine import summary

    base, noise, ev = ANALYTIC_BASE, ANALYTIC_NOISE, AnalyticEvaluator()
    mechs = select("sensor_calibration,load_line", base)
    for seed in (1, 2, 3):
        measured = _measured_of(ev.curves(base, VirtualSensor(medial_gain=0.8, lateral_gain=1.15)), seed, noise,
                                _lateral_rise)
        prob = Problem.from_measured(measured, noise)
        s = summary(diagnose(prob, base, mechs, ev), prob, base)
        assert s["verdict"] == "partly explained" and s["chosen"] == ["sensor_calibration"], seed
        for p in s["final"]["parameters"]:
            assert p["interval"].startswith("linearised"), seed
            assert p["ci95"] == pytest.approx([p["value"] - 1.96 * p["se"], p["value"] + 1.96 * p["se"]])


def test_two_mechanisms_that_mask_each_other_are_named_as_a_pair():
    """A load line 4 mm medial (medial force up) read by a sheet whose medial pad reads 15 % low
    and lateral pad 18 % high (each force back near the baseline's at 0 N m): neither mechanism
    alone has a significant held-out gain; the masked-pair search (asked for) names the pair, both
    recovered, at its Bonferroni level."""
    base, noise = ANALYTIC_BASE, ANALYTIC_NOISE
    ev = AnalyticEvaluator()
    mechs = select("sensor_calibration,load_line,cartilage_modulus", base)
    truth = dataclasses.replace(base, load_offset_ml=4.0)
    measured = _measured_of(ev.curves(truth, VirtualSensor(medial_gain=0.85, lateral_gain=1.18)), 5, noise)
    prob = Problem.from_measured(measured, noise)
    assert diagnose(prob, base, mechs, ev)["verdict"] == "unexplained"  # the search is off by default
    res = diagnose(prob, base, mechs, ev, masked_pairs=True)
    assert not any(c.gain > 0 and c.p < LEVEL_CAUSE for c in res["candidates"])  # masked: no single
    assert sorted(res["chosen"]) == ["load_line", "sensor_calibration"] and res["verdict"] == "explained"
    assert res["final"].extra["level"] == pytest.approx(LEVEL_CAUSE / 2)  # two pairs: two physical, one sensor
    theta = dict(zip(res["final"].fit.keys, res["final"].fit.theta))
    assert theta["load_line.offset_ml"] == pytest.approx(4.0, rel=0.2)
    assert theta["sensor_calibration.medial_gain"] == pytest.approx(0.85, rel=0.05)
    assert theta["sensor_calibration.lateral_gain"] == pytest.approx(1.18, rel=0.05)


def test_forward_selection_tries_a_second_mechanism_the_first_masks():
    """A medial tibial cartilage at half its modulus read by a sheet whose medial pad reads 40 %
    high and lateral 30 % low: the medial peak pressure reads about as the baseline's, so the
    cartilage alone gains little, while the calibration alone is significant. For eight noise
    seeds the pair is named, its parameters recovered; in at least one (seed 0, p = 0.024) the
    cartilage is not significant alone, so a forward selection among the significant singles
    only would stop at the calibration ("partly explained")."""
    base, noise = ANALYTIC_BASE, ANALYTIC_NOISE
    ev = AnalyticEvaluator()
    mechs = select("sensor_calibration,load_line,cartilage_modulus", base)
    truth = _soft_medial_cartilage(base)
    masked = 0
    for seed in range(8):
        measured = _measured_of(ev.curves(truth, VirtualSensor(medial_gain=1.4, lateral_gain=0.7)), seed, noise)
        res = diagnose(Problem.from_measured(measured, noise), base, mechs, ev)
        alone = {c.name: c for c in res["candidates"]}
        assert alone["sensor_calibration"].p < LEVEL_CAUSE, seed
        masked += alone["cartilage_modulus"].p >= LEVEL_CAUSE
        assert res["verdict"] == "explained", (seed, res["verdict"], res["chosen"])
        assert sorted(res["chosen"]) == ["cartilage_modulus", "sensor_calibration"], seed
        theta = dict(zip(res["final"].fit.keys, res["final"].fit.theta))
        assert theta["cartilage_modulus.medial_factor"] == pytest.approx(0.5, rel=0.2), seed
        assert theta["sensor_calibration.medial_gain"] == pytest.approx(1.4, rel=0.05), seed
        assert theta["sensor_calibration.lateral_gain"] == pytest.approx(0.7, rel=0.05), seed
    assert masked >= 1


def test_the_whole_diagnosis_writes_its_report_and_a_scenario_file_that_reads_back(tmp_path, patch):
    """run_diagnosis on the analytic stand-in with a hidden load line: diagnosis.md names it, the
    JSON holds every candidate, the extended scenario file reads back as the baseline with the
    fitted offset, and the figures (curves, residuals before and after, the pressure map with
    the pads) exist."""
    import json

    from tiknee.diagnose.pipeline import run_diagnosis
    from tiknee.io.scenario_file import read_scenario
    from tiknee.registry import classes

    base = SweepScenario(element_size=3.0, moments_nm=(0.0, 2.0, 4.0, 6.0, 8.0, -2.0, -4.0, -6.0, -8.0))
    noise = ANALYTIC_NOISE

    ev = WithMaps(patch[0])
    measured = _measured_of(ev.curves(dataclasses.replace(base, load_offset_ml=3.21), VirtualSensor()), 11, noise)
    summ = run_diagnosis(measured, base, noise, tmp_path, ev, candidates="sensor,load_line,cartilage_modulus",
                         baseline_run="given/run.h5")
    assert summ["verdict"] == "explained" and summ["chosen"] == ["load_line"]
    stored = json.loads((tmp_path / "diagnosis.json").read_text())
    assert {c["name"] for c in stored["candidates"]} == {"sensor", "load_line", "cartilage_modulus"}
    assert stored["extended"]["confirmation"]["chi2"] < stored["baseline_final"]["chi2"]
    _, sc = read_scenario(tmp_path / "extended_scenario.json", classes())
    fitted = stored["final"]["parameters"][0]["value"]
    assert sc == dataclasses.replace(base, load_offset_ml=fitted) and fitted == pytest.approx(3.21, rel=0.2)
    text = (tmp_path / "diagnosis.md").read_text()
    assert "**Verdict: explained**: load_line." in text and "## The extended model" in text
    assert "Baseline run: `given/run.h5 (copied into the cache)`" in text  # the user's file, named
    assert text.splitlines()[0].endswith(f" against {base.name}")
    for name in ("diagnosis_curves.png", "diagnosis_residuals.png", "diagnosis_residuals_extended.png",
                 "diagnosis_pressure_map.png"):
        assert (tmp_path / name).stat().st_size > 0, name


def test_a_masked_pair_is_reported_with_its_level(tmp_path, patch):
    """The masked load line and calibration of the test above through ``run_diagnosis`` (the
    command line's path, ``--masked-pairs``): the report says the pair came from the search and
    at which level its gain was tested, and the extended files hold both mechanisms."""
    import json

    from tiknee.diagnose.pipeline import run_diagnosis

    base, noise = ANALYTIC_BASE, ANALYTIC_NOISE

    ev = WithMaps(patch[0])
    truth = dataclasses.replace(base, load_offset_ml=4.0)
    measured = _measured_of(ev.curves(truth, VirtualSensor(medial_gain=0.85, lateral_gain=1.18)), 5, noise)
    summ = run_diagnosis(measured, base, noise, tmp_path, ev,
                         candidates="sensor_calibration,load_line,cartilage_modulus", masked_pairs=True,
                         baseline_run="given/run.h5")
    assert summ["verdict"] == "explained" and sorted(summ["chosen"]) == ["load_line", "sensor_calibration"]
    text = (tmp_path / "diagnosis.md").read_text()
    assert "found by the masked-pair search (2 pairs screened" in text and "at 0.005" in text
    sensor = json.loads((tmp_path / "extended_sensor.json").read_text())
    assert json.dumps(sensor).count("gain") >= 2


def test_a_forward_pair_is_reported_with_its_gain_over_the_first(tmp_path, patch):
    """The masked seed of the forward-selection test above through ``run_diagnosis``: the report
    says why the second member is in (its gain over the first alone, and its own gain alone)."""
    from tiknee.diagnose.pipeline import run_diagnosis

    base, noise = ANALYTIC_BASE, ANALYTIC_NOISE
    ev = WithMaps(patch[0])
    truth = _soft_medial_cartilage(base)
    measured = _measured_of(ev.curves(truth, VirtualSensor(medial_gain=1.4, lateral_gain=0.7)), 0, noise)
    summ = run_diagnosis(measured, base, noise, tmp_path, ev,
                         candidates="sensor_calibration,load_line,cartilage_modulus", baseline_run="given/run.h5")
    assert summ["verdict"] == "explained"
    alone = next(c for c in summ["candidates"] if c["name"] == "cartilage_modulus")
    assert alone["p"] >= LEVEL_CAUSE  # masked alone
    text = (tmp_path / "diagnosis.md").read_text()
    assert "cartilage_modulus was added to sensor_calibration by forward selection: held-out gain " in text
    assert f"alone, its own gain over the baseline was {alone['heldout_gain']:.1f}" in text


def test_a_killed_diagnosis_leaves_no_worker_behind(tmp_path):
    """The local worker processes of an evaluator end once the process that started them is
    killed (kill -9, its process group spared): none goes on solving or waiting alone."""
    import signal
    import subprocess
    import sys
    import time

    script = (  # a pool of coarse-knee workers (those are kept between jobs), each given a job
        "import sys, time\n"
        "from tiknee.diagnose.evaluate import Evaluator\n"
        "ev = Evaluator(sys.argv[1], workers=2)\n"
        "futs = [ev._submit('not a scenario file', sys.argv[1] + f'/x{i}/run.h5', 8) for i in range(2)]\n"
        "[f.exception() for f in futs]  # the workers are up: each job failed on its text\n"
        "print('pids', *ev._pools[8][0]._processes, flush=True)\n"
        "time.sleep(600)\n")
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        line = ""
        while not line.startswith("pids"):  # past Taichi's banner
            line = proc.stdout.readline()
            assert line, "the evaluator's script ended"
        pids = [int(x) for x in line.split()[1:]]
        assert len(pids) == 2 and all(process_alive(p) for p in pids)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 20.0
    while time.time() < deadline and any(process_alive(p) for p in pids):
        time.sleep(0.2)
    assert not any(process_alive(p) for p in pids), pids

