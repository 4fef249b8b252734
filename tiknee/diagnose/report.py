"""``OUT/diagnosis.md``, ``OUT/diagnosis.json`` and the figures of a diagnosis (no Taichi).

What is built so far is the first step of the diagnosis: the residuals and the named features
of the measured data against a baseline run, and whether the baseline is consistent with the
noise model. Naming a cause (fitting the mechanisms of a catalogue), extending the model and
measuring the gain are not built yet; the report says so rather than guess.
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
from .noise import NoiseModel

LEVEL = 0.05
"""Significance level of the consistency test (chi^2 of all residuals under the noise model)."""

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
        "cause": None, "cause_status": "not analysed: the mechanism catalogue and its fits are not built yet",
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


def plot_curves(measured: MeasuredData, curves, noise: NoiseModel, out_png: Path) -> Path:
    """Measured (markers, 2 sigma bars) and baseline (line) for each measured curve."""
    fig = Figure(figsize=(10, 7))
    order = np.argsort(curves.moment_Nm)
    for k, c in enumerate(CURVES):
        ax = fig.add_subplot(2, 2, k + 1)
        side = c.split("_")[0]
        ax.plot(np.asarray(curves.moment_Nm)[order], np.asarray(getattr(curves, c))[order], "-", color=_COLOUR[side],
                lw=2, label="baseline")
        if c in measured.values:
            y = measured.values[c]
            ok = ~np.isnan(y)
            ax.errorbar(measured.moment_Nm[ok], y[ok], yerr=2 * noise.sigma(c, y[ok]), fmt="o", ms=4, mfc="none",
                        color=_COLOUR[side], capsize=2, label="measured, 2 sigma")
        ax.set_title(c.replace("_", " "), fontsize=9)
        _finish(ax, UNIT_OF[c])
    return _save(fig, out_png)


def plot_residuals(rows, out_png: Path) -> Path:
    """z = (measured - model) / sigma per curve against the moment, with the 2 sigma band."""
    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot(1, 1, 1)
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
