"""``OUT/diagnosis.md``, ``OUT/diagnosis.json`` and the figures of a diagnosis (no Taichi).

:func:`diagnose_run` is the first step alone (``tiknee diagnose --run RUN.h5 --no-cause``): the
residuals and the named features of the measured data against a baseline run, and whether the
baseline is consistent with the noise model. :func:`write_report` adds the cause
(:mod:`tiknee.diagnose.pipeline`): every candidate ranked, the decision, the extended model and
its gain.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..io import RunFile
from ..post.compartments import compartment_curves
from .features import consistency, features, model_at, residuals
from .measured import CURVES, UNIT_OF, MeasuredData
from .engine import LEVEL_NOISE as LEVEL  # the consistency test's level is the engine's
from .noise import NoiseModel
from .sensor import VirtualSensor

_COLOUR = {"medial": "tab:blue", "lateral": "tab:red"}


def diagnose_run(measured: MeasuredData, run_path: str | Path, out_dir: str | Path,
                 noise: NoiseModel | None = None) -> dict:
    """Compare ``measured`` with the run file's curves; write the report, JSON and figures into
    ``out_dir``; returns the JSON's content."""
    noise = noise or NoiseModel()
    out = Path(out_dir)
    with RunFile(run_path) as run:
        name = str(run.meta.get("scenario_name"))
        sweep = run.n_states and "moment_Nm" in run.state_attrs(0) and "prescribed_flexion_deg" not in \
            run.state_attrs(0) and any(p.get("tibial", False) for p in run.contact_passes.values())
        if not sweep:
            raise ValueError(f"{run_path}: not a varus/valgus sweep of the knee ('{name}', {run.n_states} states); "
                             "a diagnosis compares a sweep's compartment curves")
        curves, _ = compartment_curves(run).unique_by_moment()
    measured.check_moments(curves.moment_Nm, name)
    out.mkdir(parents=True, exist_ok=True)
    rows = residuals(measured, curves, noise)
    test = consistency(rows)
    feats = features(measured, curves, noise)
    consistent = test["p"] >= LEVEL
    result = {
        "measured": measured.source, "baseline_run": str(run_path), "baseline_scenario": name,
        "noise": noise.__dict__, "level": LEVEL, "consistency": test,
        "verdict": ("no discrepancy beyond noise" if consistent else "the baseline is not consistent with the "
                    "noise model"),
        "cause": None, "cause_status": "not analysed: the residuals and features were asked for alone (--no-cause)",
        "features": [f.as_dict() for f in feats], "residuals": [r.as_dict() for r in rows],
    }
    (out / "diagnosis.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    figures = [plot_curves(measured, curves, noise, out / "diagnosis_curves.png"),
               plot_residuals(rows, out / "diagnosis_residuals.png")]
    (out / "diagnosis.md").write_text(_markdown(result, feats, figures), encoding="utf-8")
    return result


def _g(x, nd=3) -> str:
    return "-" if x is None else f"{x:.{nd}g}"


def _markdown(result: dict, feats, figures) -> str:
    t = result["consistency"]
    lines = [f"# Diagnosis: {Path(result['measured']).name} against {result['baseline_scenario']}", "",
             f"Baseline run: `{result['baseline_run']}`. Noise model: " + ", ".join(
                 f"{k} {v:g}" for k, v in result["noise"].items()) + " (relative, and floors in N and MPa).", "",
             "## Is the baseline consistent with the measurement?", "",
             f"chi^2 = {t['chi2']:.1f} over {t['dof']} residuals, p = {t['p']:.3g} (level {result['level']:g}): "
             f"**{result['verdict']}**.", "",
             "| curve | residuals | chi^2 | p |", "|---|---|---|---|"]
    for c, v in t["per_curve"].items():
        lines.append(f"| {c.replace('_', ' ')} | {v['dof']} | {v['chi2']:.1f} | {v['p']:.3g} |")
    lines += ["", "## What the simulation gets wrong", "",
              "Features of the measured curves against the baseline's, with the measurement's sigma; |z| > 2 "
              "in bold.", "", "| feature | unit | measured | sigma | model | z | meaning |",
              "|---|---|---|---|---|---|---|"]
    for f in sorted(feats, key=lambda f: -abs(f.z) if f.z is not None else 0.0):
        z = "-" if f.z is None else (f"**{f.z:+.1f}**" if abs(f.z) > 2 else f"{f.z:+.1f}")
        lines.append(f"| {f.name} | {f.unit} | {_g(f.measured)} | {_g(f.sigma, 2)} | {_g(f.model)} | {z} | "
                     f"{f.meaning} |")
    lines += ["", "## Cause", "", f"Not analysed: {result['cause_status'].split(': ', 1)[1]}. No cause is named.", "",
              "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    return "\n".join(lines) + "\n"


def plot_curves(measured: MeasuredData, curves, noise: NoiseModel, out_png: Path, extended=None) -> Path:
    """Measured (markers, 2 sigma bars), baseline (line) and the extended model (dashed) for each
    measured curve."""
    fig = Figure(figsize=(10, 7))
    order = np.argsort(curves.moment_Nm)
    for k, c in enumerate(CURVES):
        ax = fig.add_subplot(2, 2, k + 1)
        side = c.split("_")[0]
        ax.plot(np.asarray(curves.moment_Nm)[order], np.asarray(getattr(curves, c))[order], "-", color=_COLOUR[side],
                lw=2, label="baseline")
        if extended is not None:
            eo = np.argsort(extended.moment_Nm)
            ax.plot(np.asarray(extended.moment_Nm)[eo], np.asarray(getattr(extended, c))[eo], "--", color="k",
                    lw=1.5, label="extended")
        if c in measured.values:
            y = measured.values[c]
            ok = ~np.isnan(y)
            ax.errorbar(measured.moment_Nm[ok], y[ok], yerr=2 * noise.sigma(c, y[ok]), fmt="o", ms=4, mfc="none",
                        color=_COLOUR[side], capsize=2, label="measured, 2 sigma")
        ax.set_title(c.replace("_", " "), fontsize=9)
        _finish(ax, UNIT_OF[c])
    return _save(fig, out_png)


def plot_residuals(rows, out_png: Path, title: str = "baseline") -> Path:
    """z = (measured - model) / sigma per curve against the moment, with the 2 sigma band."""
    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot(1, 1, 1)
    ax.set_title(f"residuals of the {title}", fontsize=9)
    for c, marker in zip(CURVES, ("o", "s", "^", "v")):
        pts = [(r.moment_Nm, r.z) for r in rows if r.curve == c]
        if pts:
            x, z = np.array(pts).T
            ax.plot(x, z, marker, mfc="none", color=_COLOUR[c.split("_")[0]], label=c.replace("_", " "))
    ax.axhspan(-2, 2, color="0.9", zorder=0)
    _finish(ax, "z = (measured - model) / sigma")
    return _save(fig, out_png)


def _finish(ax, ylabel: str) -> None:
    ax.set_xlabel("moment (N m): valgus < 0 < varus")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _save(fig: Figure, out_png: Path) -> Path:
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(out_png, dpi=120)
    return out_png


__all__ = ["diagnose_run", "model_at", "LEVEL"]


def _pct(d: dict, c: str, kind: str) -> str:
    v = d.get(c, {}).get(kind)
    return "-" if v is None else f"{v:.1f}"


def param_text(p: dict) -> str:
    """One fitted parameter as the report and the command line print it: value, standard error,
    unit, and the profile-likelihood interval where it has one."""
    unit = "" if p["unit"] == "-" else f" {p['unit']}"
    se = "(not seen by the data)" if p["se"] is None else f"+- {p['se']:.2g}"
    ci = p.get("ci95")
    if ci is not None and p.get("interval") == "profile likelihood":
        se += f"{unit}, 95 % profile interval [{ci[0]:.3g}, {ci[1]:.3g}]"
    return f"{p['key'].split('.', 1)[1]} = {p['value']:.3g} {se}{unit}"


def _cause_lines(s: dict) -> list[str]:
    base = s["baseline"]
    screen = s["screen"]
    mesh = ("the baseline's own mesh and states" if screen["same_as_final"] else
            f"a screening knee of {screen['element_size']:g} mm elements at "
            f"{', '.join(f'{m:g}' for m in screen['moments_nm'])} N m")
    lines = ["## Cause", "",
             f"Candidates fitted on {mesh} ({s['rows']} measured values; sweeps run for this diagnosis: "
             f"{s['sweeps_run']}). Test of a cause: {s['test']}; the chosen model's own consistency: chi^2 test "
             f"at level {s['level_noise']:g}.", "",
             f"**Verdict: {s['verdict']}**" + (f": {' + '.join(s['chosen'])}" if s["chosen"] else "") + ".", ""]
    if s.get("final"):
        f = s["final"]
        lines += [f"The named model: {f['name']}, " + "; ".join(param_text(p) for p in f["parameters"]) +
                  f". chi^2 {base['chi2']:.1f} -> {f['chi2']:.1f} over {s['rows']} values (p = "
                  f"{f['p_consistent']:.3g} with {len(f['parameters'])} parameters fitted); held-out gain "
                  f"{f['heldout_gain']:.1f} (p = {f['p']:.2g}).", ""]
        if f.get("masked"):
            lines += [f"No single candidate was significant; this pair was found by the masked-pair search "
                      f"({f['pairs_screened']} pairs screened, so its gain over the baseline was tested at "
                      f"{f['level']:.2g}, and over each member alone at {s['level_cause']:g}).", ""]
        elif "p_over_first" in f:  # a pair by forward selection: why its second member is in
            first, second = f["name"].split("+", 1)
            alone = next((c for c in s["candidates"] if c["name"] == second), None)
            lines += [f"{second} was added to {first} by forward selection: held-out gain "
                      f"{f['gain_over_first']:.1f} over {first} alone (p = {f['p_over_first']:.2g})" +
                      (f"; alone, its own gain over the baseline was {alone['heldout_gain']:.1f} (p = "
                       f"{alone['p']:.2g})" if alone else "") + ".", ""]
        others = [r for r in s.get("not_distinguished", []) if r["name"] not in s["chosen"]]
        if others:
            lines += ["Not distinguished from the named cause by these data (its held-out prediction is not "
                      "significantly better than theirs): " + "; ".join(
                          f"{r['name']} (chi^2 {r['chi2']:.1f}, p = {r['p_best_better']:.2g})"
                          for r in others) + ".", ""]
        elif not f.get("masked"):  # a masked pair is compared with its members only
            lines += ["Every other fitted candidate predicts the held-out data significantly worse.", ""]
    if s["verdict"] == "partly explained":
        lines += ["The chosen model still misfits: the remaining residual is an effect the catalogue does not hold, "
                  "or one it holds only in part. No catalogue entry is named with confidence.", ""]
    lines += ["| candidate | parameters | chi^2 | chi^2 held-out | held-out gain | p | AIC | sweeps | fit |",
              "|---|---|---|---|---|---|---|---|---|",
              f"| baseline | - | {base['chi2']:.1f} | {base['chi2']:.1f} | 0 | - | {base['aic']:.1f} | - | - |"]
    for c in s["candidates"] + [p for p in s["pairs"] if "parameters" in p]:
        lines.append(f"| {c['name']} | {'; '.join(param_text(p) for p in c['parameters'])} | {c['chi2']:.1f} | "
                     f"{c['chi2_cv']:.1f} | {c['heldout_gain']:.1f} | {c['p']:.2g} | {c['aic']:.1f} | "
                     f"{c['evaluations']} | {'fitted' if c['refined'] else 'linearised'} |")
    lines += ["", "FSE (%) against the measured values, absolute / normalised, in-sample and held-out:", "",
              "| model | " + " | ".join(c.replace("_", " ") for c in base["fse"]) + " |",
              "|---|" + "---|" * len(base["fse"])]
    rows = [("baseline", base["fse"], None)] + [(c["name"], c["fse"], c["fse_cv"]) for c in
                                               s["candidates"] + [p for p in s["pairs"] if "parameters" in p]]
    for name, fse, cv in rows:
        cells = []
        for c in base["fse"]:
            cell = f"{_pct(fse, c, 'abs')} / {_pct(fse, c, 'norm')}"
            if cv is not None:
                cell += f" (held-out {_pct(cv, c, 'abs')} / {_pct(cv, c, 'norm')})"
            cells.append(cell)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    measured = ", ".join(f"{k.replace('_', ' ')} {_g(v)}" for k, v in s.get("measured_features", {}).items())
    lines += ["", "Lift-off (N m) and the medial share at 0 N m (%) of the fitted candidates (measured at the "
              f"screening states: {measured}):", "",
              "| model | varus lift-off | valgus lift-off | medial share 0 |", "|---|---|---|---|",
              f"| baseline | {_g(base.get('lift_off_varus'))} | {_g(base.get('lift_off_valgus'))} | "
              f"{_g(base.get('medial_share_0'))} |"]
    for c in s["candidates"] + [p for p in s["pairs"] if "parameters" in p]:
        if "lift_off_varus" in c:
            lines.append(f"| {c['name']} | {_g(c.get('lift_off_varus'))} | {_g(c.get('lift_off_valgus'))} | "
                         f"{_g(c.get('medial_share_0'))} |")
    ext = s.get("extended")
    if ext:
        lines += ["", "## The extended model", "",
                  f"Scenario file `{ext['scenario_file']}` (`tiknee run --scenario-file {ext['scenario_file']}`), "
                  f"measurement model `{ext['sensor_file']}`. Its sweep at the final mesh "
                  f"({s['final_mesh']['element_size']:g} mm, {len(s['final_mesh']['moments_nm'])} states):", ""]
        conf = ext.get("confirmation")
        if conf is None:
            lines.append("Not rerun (--no-confirm).")
        elif "error" in conf:
            lines.append(f"The confirmation sweep failed: {conf['error']}")
        else:
            bf = s["baseline_final"]
            lines += ["| | baseline | extended |", "|---|---|---|",
                      f"| chi^2 ({bf['rows']} values) | {bf['chi2']:.1f} | {conf['chi2']:.1f} |"]
            for c in bf["fse"]:
                lines.append(f"| FSE {c.replace('_', ' ')}, abs / norm (%) | {_pct(bf['fse'], c, 'abs')} / "
                             f"{_pct(bf['fse'], c, 'norm')} | {_pct(conf['fse'], c, 'abs')} / "
                             f"{_pct(conf['fse'], c, 'norm')} |")
            for k in ("lift_off_varus", "lift_off_valgus", "medial_share_0"):
                lines.append(f"| {k.replace('_', ' ')} | {_g(bf.get(k))} | {_g(conf.get(k))} |")
    return lines + [""]


def write_report(out: Path, measured: MeasuredData, noise: NoiseModel, summ: dict, base_curves: dict,
                 ext_curves: dict | None, sensor_maps=None, *, baseline_run: str, baseline_scenario: str) -> Path:
    """diagnosis.md / .json with the features against the final baseline and the cause, and the
    figures: measured vs baseline vs extended, the residuals before and after. ``baseline_run``:
    where the baseline's run file came from; ``baseline_scenario``: its name."""
    from .sensor import curves_of as _curves_obj

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    curves = _curves_obj(base_curves, "baseline")
    rows = residuals(measured, curves, noise)
    test = consistency(rows)
    feats = features(measured, curves, noise)
    summ.update({"measured": measured.source, "noise": noise.__dict__, "level": LEVEL, "consistency": test,
                 "features": [f.as_dict() for f in feats], "residuals": [r.as_dict() for r in rows]})
    figures = [plot_curves(measured, curves, noise, out / "diagnosis_curves.png",
                           extended=None if ext_curves is None else _curves_obj(ext_curves, "extended")),
               plot_residuals(rows, out / "diagnosis_residuals.png")]
    if sensor_maps is not None:
        data, sensor = sensor_maps
        figures.append(plot_pressure_map(data, sensor, out / "diagnosis_pressure_map.png",
                                         title="sense areas of the extended sensor" if sensor != VirtualSensor()
                                         else "pads of the ideal sensor"))
    if ext_curves is not None:
        after = residuals(measured, _curves_obj(ext_curves, "extended"), noise)
        summ["residuals_extended"] = [r.as_dict() for r in after]
        figures.append(plot_residuals(after, out / "diagnosis_residuals_extended.png", title="extended model"))
    (out / "diagnosis.json").write_text(json.dumps(summ, indent=2, default=float) + "\n", encoding="utf-8")
    step1 = {"measured": measured.source, "baseline_run": baseline_run,
             "baseline_scenario": baseline_scenario, "noise": noise.__dict__, "level": LEVEL, "consistency": test,
             "verdict": ("no discrepancy beyond noise" if test["p"] >= LEVEL else
                         "the baseline is not consistent with the noise model"), "cause_status": ": "}
    text = _markdown(step1, feats, [])
    text = text[:text.index("## Cause")] + "\n".join(_cause_lines(summ)) + "\n## Figures\n\n" + "\n".join(
        f"![{p.stem}]({p.name})" for p in figures) + "\n"
    (out / "diagnosis.md").write_text(text, encoding="utf-8")
    return out / "diagnosis.md"


def plot_pressure_map(data, sensor, out_png: Path, title: str = "") -> Path:
    """The tibial contact pressure at 0 N m and the largest varus and valgus moments (the nodes'
    reference positions seen from above, medial to the right), with the sensor's pads (dashed)
    and sense areas (orange) drawn (``data``: a :class:`~tiknee.diagnose.sensor.SensorData`)."""
    from matplotlib.patches import Ellipse, Rectangle

    m = np.asarray(data.moment_Nm)
    picks = [int(np.argmin(np.abs(m)))]
    if np.any(m > 0):
        picks.append(int(np.argmax(m)))
    if np.any(m < 0):
        picks.append(int(np.argmin(m)))
    vmax = max(float(np.max(data.pressure[i], initial=0.0)) for i in picks) or 1.0
    fig = Figure(figsize=(4.2 * len(picks), 4.2))
    for k, i in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), k + 1)
        p = data.pressure[i]
        sc = ax.scatter(data.xy[:, 0], data.xy[:, 1], c=p, s=6, cmap="viridis", vmin=0.0, vmax=vmax)
        for centre, semi in data.feet.values():
            c = np.asarray(centre, float) + (sensor.offset_ml, sensor.offset_ap)
            ax.add_patch(Rectangle((c[0] - 0.5 * sensor.pad_ml, c[1] - 0.5 * sensor.pad_ap), sensor.pad_ml,
                                   sensor.pad_ap, angle=sensor.rotation_deg, rotation_point="center", fill=False,
                                   ec="0.4", lw=1.0, ls="--"))
            a, b = semi[0] - sensor.uncovered, semi[1] - sensor.uncovered
            if a > 0 and b > 0:
                ax.add_patch(Ellipse(tuple(c), 2 * a, 2 * b, angle=sensor.rotation_deg, fill=False, ec="tab:orange",
                                     lw=1.2))
        ax.autoscale_view()
        ax.set_xlim(-70, 70)
        ax.set_ylim(-45, 45)
        ax.set_aspect("equal")
        ax.set_title(f"{m[i]:+g} N m" + (f" ({title})" if title else ""), fontsize=9)
        ax.set_xlabel("x (mm), medial >")
        ax.set_ylabel("y (mm), anterior >")
        if k == len(picks) - 1:
            fig.colorbar(sc, ax=ax, label="pressure (MPa)", shrink=0.8)
    return _save(fig, out_png)
