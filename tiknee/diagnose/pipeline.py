"""``tiknee diagnose`` end to end: features, cause, extended scenario, confirmation, report.

The baseline (the scenario at its own mesh, the "final" one) is run through the evaluator's
cache, and the features of :mod:`.features` are taken against it. The cause is sought on the
screening scenario: the baseline itself, or a coarser mesh and a subset of the moments where
``screen`` says so (each figure of the report says which mesh it comes from). The chosen
mechanisms at their fitted values are then applied to the final baseline, written as the
extended scenario file, and its sweep is run at the final mesh to confirm: the gain table's
"final" columns compare the baseline and the extended model there, with the same measurement
model.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .engine import diagnose, fse_table, summary
from .features import features
from .fit import Problem
from .mechanisms import CATALOGUE, apply, select
from .sensor import VirtualSensor
from .sensor import curves_of as _curves_obj


def _feature_values(measured, curves, noise) -> dict:
    return {f.name: f.model for f in features(measured, curves, noise, draws=50)
            if f.name.startswith(("lift_off", "medial_share"))}


def _subset(measured, moments):
    """The measured data at the given states only."""
    from .measured import MeasuredData

    keep = np.array([np.any(np.abs(np.asarray(moments, float) - m) <= 1e-6) for m in measured.moment_Nm])
    return MeasuredData(measured.source, measured.moment_Nm[keep], {c: v[keep] for c, v in measured.values.items()})


def run_diagnosis(measured, baseline, noise, out: Path, evaluator, *, screen=None, candidates: str | None = None,
                  refine: int | None = None, max_evals: int = 4, masked_pairs: bool = False, confirm: bool = True,
                  log=None, baseline_run: str | None = None) -> dict:
    """The whole diagnosis into ``out`` (see the module docstring); returns diagnosis.json's content.

    ``baseline``: the final scenario; ``screen``: the screening scenario (None: the baseline);
    ``baseline_run``: the user's run file of the baseline, if one was given (the report names it)."""
    from .report import write_report

    say = log or (lambda *_: None)
    out = Path(out)
    mechanisms = select(candidates, baseline)
    screen = screen or baseline
    measured.check_moments(baseline.moments_nm, baseline.name)
    prob = Problem.from_measured(measured, noise, screen.moments_nm)
    if len(prob.y) == 0:
        raise ValueError(f"{measured.source}: no measured value at the screening states "
                         f"({', '.join(f'{m:g}' for m in screen.moments_nm)} N m)")
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=1) as side:
        say("baseline sweep")
        base_job = side.submit(evaluator.ensure, [baseline])  # beside the screening's sweeps
        result = diagnose(prob, screen, mechanisms, evaluator, refine=refine, max_evals=max_evals,
                           masked_pairs=masked_pairs, log=say)
        status = base_job.result()
    if status[0]:
        raise RuntimeError(f"the baseline sweep failed: {status[0]}")
    base_curves = evaluator.curves(baseline, VirtualSensor())
    summ = summary(result, prob, screen)
    sub = _subset(measured, screen.moments_nm)
    summ["measured_features"] = {f.name: f.measured for f in features(sub, _curves_obj(
        evaluator.curves(screen, VirtualSensor()), "b"), noise, draws=50)
        if f.name in ("lift_off_varus", "lift_off_valgus", "medial_share_0")}
    summ["baseline"].update(_feature_values(sub, _curves_obj(evaluator.curves(screen, VirtualSensor()), "b"), noise))
    for entry in summ["candidates"] + [p for p in summ["pairs"] if "parameters" in p]:
        if entry["refined"]:  # the fitted point is a sweep in the cache: its lift-off and share
            mechs = [CATALOGUE[n] for n in entry["name"].split("+")]
            sc, sensor = apply(screen, mechs, {p["key"]: p["value"] for p in entry["parameters"]})
            if not evaluator.ensure([sc])[0]:
                entry.update(_feature_values(sub, _curves_obj(evaluator.curves(sc, sensor), "c"), noise))
    summ["screen"] = {"element_size": screen.element_size, "moments_nm": list(screen.moments_nm),
                      "same_as_final": screen == baseline}
    summ["final_mesh"] = {"element_size": baseline.element_size, "moments_nm": list(baseline.moments_nm)}
    full = Problem.from_measured(measured, noise, baseline.moments_nm)
    m_base = full.vector(base_curves)
    summ["baseline_final"] = {"chi2": full.chi2(m_base), "rows": len(full.y), "fse": fse_table(full, m_base),
                              **_feature_values(measured, _curves_obj(base_curves, "baseline"), noise)}
    extended = None
    if result.get("final") is not None:
        final = result["final"]
        values = dict(zip(final.fit.keys, final.fit.theta))
        ext_scenario, ext_sensor = apply(baseline, final.mechanisms, values)
        from ..io.scenario_file import scenario_text
        from ..registry import name_of

        (out / "extended_scenario.json").write_text(scenario_text(name_of(ext_scenario), ext_scenario),
                                                    encoding="utf-8")
        (out / "extended_sensor.json").write_text(json.dumps(ext_sensor.as_dict(), indent=2) + "\n",
                                                  encoding="utf-8")
        summ["extended"] = {"scenario_file": "extended_scenario.json", "sensor_file": "extended_sensor.json",
                            "values": values}
        if confirm:
            say("confirmation: the extended scenario at the final mesh")
            status = evaluator.ensure([ext_scenario])
            if status[0]:
                summ["extended"]["confirmation"] = {"error": status[0]}
            else:
                ext_curves = evaluator.curves(ext_scenario, ext_sensor)
                m_ext = full.vector(ext_curves)
                extended = ext_curves
                summ["extended"]["confirmation"] = {
                    "chi2": full.chi2(m_ext), "rows": len(full.y), "fse": fse_table(full, m_ext),
                    **_feature_values(measured, _curves_obj(ext_curves, "extended"), noise)}
    summ["catalogue"] = {name: m.meaning for name, m in CATALOGUE.items()}
    summ["sweeps_run"] = evaluator.sweeps_run
    sensor = ext_sensor if result.get("final") is not None else VirtualSensor()
    run_label = (f"{baseline_run} (copied into the cache)" if baseline_run is not None
                 else f"{evaluator.path(baseline)} (run for this diagnosis, or found in the cache)")
    write_report(out, measured, noise, summ, base_curves, extended,
                 sensor_maps=(evaluator.sensor_data(baseline), sensor), baseline_run=run_label,
                 baseline_scenario=baseline.name)
    return summ
