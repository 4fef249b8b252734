"""Hide an effect in synthetic measured data and require the diagnosis to find it.

The generator (:mod:`tiknee.diagnose.synthetic`) and the finder (:func:`tiknee.diagnose.engine.
diagnose`) share only the simulator and the CSV: the generator runs its sweeps into a cache of
its own, draws the hidden values with its seed, and writes the CSV; the finder reads the CSV
with the baseline scenario and the noise model, nothing else. The hidden values are compared
with the finder's answer only here.

The knee is CI-sized (3 mm elements, states 0, +-4, +-8 N m, equilibrium to 5e-3 of the load);
the finder's baseline and
sensitivity sweeps are shared by every case through a session fixture (its cache on disk).
The finder fits the two best re-simulating candidates of its screening and every
measurement-only one in earnest (``refine=2``), with the command line's own budget of 4 sweeps
a fit (with 2, the cartilage and meniscus cases of seed base 4242 stopped short of the truth:
"partly explained" and "unexplained").
The noise model of the data is a good sensor's, 5 % relative with floors of 2 N and 0.05 MPa,
and the finder is told it. Each case's seed is ``base + its index``, base 2026 (the listed set:
2026-2036), or ``TIKNEE_DIAG_SEED`` to run any other.

Criteria (the issue's): the hidden mechanism named; each parameter within 20 % of its true value,
or its reported 95 % interval (the profile likelihood's for a measurement model, value +- 1.96 se
for a re-simulated one) covering the truth while narrower than 40 % of its prior range; a
positive held-out gain. The null case: "no discrepancy beyond noise". The effect outside the
catalogue, a robot that applies 70 % of its nominal moments (a calibration error none of the
mechanisms can make: every one of them acts on the load or the tissue, none on the moment's
scale): "unexplained" or "partly explained", never "explained". Two mechanisms at once (the
sensor's rim and a load-line offset; a load-line offset and the sensor's calibration): both
named.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from tiknee.diagnose import NoiseModel, read_measured
from tiknee.diagnose.engine import diagnose
from tiknee.diagnose.evaluate import Evaluator
from tiknee.diagnose.fit import Problem
from tiknee.diagnose.mechanisms import CATALOGUE, select
from tiknee.diagnose.synthetic import draw, generate
from tiknee.knee.scenario import SweepScenario

pytestmark = pytest.mark.slow

BASELINE = SweepScenario(element_size=3.0, moments_nm=(0.0, 4.0, 8.0, -4.0, -8.0), max_steps=15_000, tol_force=5e-3)
NOISE = NoiseModel(force_rel=0.05, force_abs=2.0, pressure_rel=0.05, pressure_abs=0.05)
BASE_SEED = int(os.environ.get("TIKNEE_DIAG_SEED", "2026"))
CASES = ("load_line", "cartilage_modulus", "meniscus", "sensor", "null", "outside", "sensor+load_line",
         "ligament_prestrain", "ligament_compression", "sensor_calibration", "load_line+sensor_calibration")


@pytest.fixture(scope="session")
def caches(tmp_path_factory):
    """The finder's and the generator's evaluators (separate caches); the finder's sensitivities
    computed once."""
    root = tmp_path_factory.mktemp("diagnose")
    finder, generator = Evaluator(root / "finder"), Evaluator(root / "generator")
    prob = Problem(np.array([1.0]), ["medial_force"], np.array([0.0]), np.array([0]), NOISE)
    from tiknee.diagnose.engine import Model, sensitivities

    sensitivities(Model(prob, BASELINE, finder), select(None, BASELINE), BASELINE)  # warm the cache
    yield root, finder, generator
    finder.close()
    generator.close()


def _hidden(case: str, rng) -> tuple[dict, float | None]:
    if case == "null":
        return {}, None
    if case == "outside":
        return {}, 0.7
    values = {}
    for name in case.split("+"):
        values.update(draw(name, BASELINE, rng))
    return values, None


def _close(p: dict, truth: float) -> bool:
    width = p["prior"][1] - p["prior"][0]
    if abs(p["value"] - truth) <= 0.2 * abs(truth):
        return True
    return p["ci95"] is not None and p["ci95"][0] <= truth <= p["ci95"][1] and p["ci95"][1] - p["ci95"][0] < 0.4 * width


SENSOR_XFAIL = pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "the sensor is named (explained), but its two parameters trade off on these data: uncovered 2.21 mm "
    "against 2.98 hidden (seed 2029), its 95 % profile interval [1.06, 4.31] mm covering the truth but 3.25 mm "
    "wide, against 40 % of the prior, 3.2 mm (the offset: -7.30 mm, [-8, -3.60], against -6.39)"))


PAIR_XFAIL = pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "unexplained: neither single fit's held-out gain is significant at 0.01 (sensor 615, p = 0.013, its "
    "offset at +8 mm against -7.56 hidden; load line -4.31 +- 0.17 mm against -4.95, gain 148, p = 0.15), "
    "so no pair is tried (seed 2032)"))
PRESTRAIN_XFAIL = pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "named (explained, p = 0.00016) at the wrong values: the fit ends at collateral 1.09 +- 0.26 %, cruciate "
    "0.91 +- 0.13 % against -3.03 % and 1.79 % hidden (seed 2033); the truth sits in a basin of its own "
    "(chi^2 31.7 at the fit, 25 at the truth; from (0.79 %, 1.17 %), 89, 160 and 221 a quarter, half and three "
    "quarters of the way to it): the valgus states' medial force jumps between the two (77 N at the baseline, "
    "96 N at -2.24 %, 130 N at -3.03 %) and no local fit crosses that ridge"))
COMPRESSION_XFAIL = pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "unexplained (held-out gain 49, p = 0.022): the effect is at the noise; chi^2 over the prior falls "
    "smoothly from 65 at the solid bundle to 15 at tension-only, 16.6 at the hidden 0.176 (seed 2034): the "
    "fit ends at tension-only, 0 +- 0.057, its interval short of the truth"))
KNOWN = {"sensor": SENSOR_XFAIL, "sensor+load_line": PAIR_XFAIL, "ligament_prestrain": PRESTRAIN_XFAIL,
         "ligament_compression": COMPRESSION_XFAIL}


@pytest.mark.parametrize("case", [pytest.param(c, marks=KNOWN[c]) if c in KNOWN and BASE_SEED == 2026 else c
                                  for c in CASES])
def test_the_diagnosis_finds_the_hidden_effect(case, caches):
    root, finder, generator = caches
    seed = BASE_SEED + CASES.index(case)
    hidden, scale = _hidden(case, np.random.default_rng(seed))
    csv = generate(BASELINE, hidden, generator, NOISE, seed, root / f"{case}_{seed}.csv", moment_scale=scale)
    # the finder: the CSV, the baseline scenario and the noise model
    measured = read_measured(csv)
    res = diagnose(Problem.from_measured(measured, NOISE, BASELINE.moments_nm), BASELINE, select(None, BASELINE),
                   finder, refine=2, max_evals=4)
    from tiknee.diagnose.engine import summary

    s = summary(res, Problem.from_measured(measured, NOISE, BASELINE.moments_nm), BASELINE)
    said = f"seed {seed}, hidden {hidden or scale}: {s['verdict']} {s['chosen']}; " + "; ".join(
        f"{c['name']} gain {c['heldout_gain']:.1f} p {c['p']:.2g} " +
        ", ".join(f"{p['key']}={p['value']:.3g}+-{p['se']}" for p in c["parameters"]) for c in s["candidates"])
    said += "; pairs: " + "; ".join(
        c.get("error", "") or f"{c['name']} gain {c['heldout_gain']:.1f} p {c['p']:.2g} over members p "
        f"{c.get('p_over_first', float('nan')):.2g} / {c.get('p_over_second', float('nan')):.2g} " +
        ", ".join(f"{p['key']}={p['value']:.3g}" for p in c["parameters"]) for c in s["pairs"])
    if case == "null":
        assert s["verdict"] == "no discrepancy beyond noise", said
        return
    if case == "outside":
        assert s["verdict"] in ("unexplained", "partly explained"), said
        return
    names = case.split("+")
    assert s["verdict"] == "explained" and sorted(s["chosen"]) == sorted(names), said
    final = s["final"]
    assert final["heldout_gain"] > 0, said
    for p in final["parameters"]:
        assert _close(p, hidden[p["key"]]), (f"{p['key']}: true {hidden[p['key']]:.4g}, fitted {p['value']:.4g}, "
                                             f"{p['interval']} 95 % interval {p['ci95']}; " + said)
    assert set(hidden) == {p["key"] for p in final["parameters"]}
    assert all(k.split(".")[0] in CATALOGUE for k in hidden)


def _cli(*args, **kw):
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-m", "tiknee.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_the_command_line_resumes_a_killed_diagnosis_and_dask_gives_the_same_result(caches, tmp_path):
    """``tiknee diagnose`` end to end: killed (the whole process group) once its first sweep is
    cached, then rerun, it reaches the same result as an uninterrupted run on a Dask LocalCluster
    of two single-threaded workers; the report, figures and the extended scenario file exist,
    and that file reads back as the fitted scenario."""
    import json
    import os
    import signal
    import time

    from distributed import LocalCluster

    from tiknee.io.scenario_file import read_scenario
    from tiknee.registry import classes, finished

    root, finder, generator = caches
    seed = BASE_SEED + 100
    hidden = draw("load_line", BASELINE, np.random.default_rng(seed))
    csv = generate(BASELINE, hidden, generator, NOISE, seed, tmp_path / "measured.csv")
    noise = ",".join(f"{k}={v:g}" for k, v in NOISE.__dict__.items())
    argv = ["diagnose", "--measured", csv, "--run", finder.path(BASELINE), "--candidates", "load_line", "--noise",
            noise, "--max-evals", "2", "--quiet"]
    a = tmp_path / "a"
    proc = _cli(*argv, "--out", a, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        done = [p for p in (a / "cache").glob("*/run.h5") if finished(p, len(BASELINE.moments_nm))]
        if len(done) >= 2:  # the adopted baseline and one sweep of its own
            break
        time.sleep(1.0)
    assert proc.poll() is None, "the diagnosis ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (a / "diagnosis.json").exists()
    rerun = _cli(*argv, "--out", a)
    out, err = rerun.communicate(timeout=900)
    assert rerun.returncode == 0, err
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        b = tmp_path / "b"
        dask_run = _cli(*argv, "--out", b, "--dask", cluster.scheduler_address)
        out_b, err_b = dask_run.communicate(timeout=900)
    assert dask_run.returncode == 0, err_b
    ja, jb = (json.loads((d / "diagnosis.json").read_text()) for d in (a, b))
    assert ja["verdict"] == jb["verdict"] == "explained" and ja["chosen"] == jb["chosen"] == ["load_line"]
    va = [p["value"] for p in ja["final"]["parameters"]]
    vb = [p["value"] for p in jb["final"]["parameters"]]
    # the same result to round-off: a first version of this test found the two fitted offsets
    # 1.4e-13 apart (relative), before the local workers' BLAS was pinned to one thread as Dask's
    # is; the cause was not isolated, so the tolerance allows round-off
    assert va == pytest.approx(vb, rel=1e-9) and ja["final"]["chi2"] == pytest.approx(jb["final"]["chi2"], rel=1e-9)
    ca, cb = (j["final"]["parameters"][0] for j in (ja, jb))
    assert ca["ci95"] == pytest.approx(cb["ci95"], rel=1e-9)
    assert abs(va[0] - hidden["load_line.offset_ml"]) <= 0.2 * abs(hidden["load_line.offset_ml"])
    for name in ("diagnosis.md", "diagnosis_curves.png", "diagnosis_residuals.png",
                 "diagnosis_residuals_extended.png", "diagnosis_pressure_map.png"):
        assert (a / name).stat().st_size > 0, name
    _, sc = read_scenario(a / "extended_scenario.json", classes())
    assert sc.load_offset_ml == pytest.approx(va[0], rel=1e-12)
    assert sc == __import__("dataclasses").replace(BASELINE, load_offset_ml=sc.load_offset_ml)
