"""Figures 11 and 12 of Mootanah et al. (2014) with tiknee's curves added (matplotlib, Agg canvas).

Measured values are markers, the paper's FE model dashed, tiknee solid; medial blue, lateral red.
Figures are drawn on an Agg canvas without pyplot, so no global backend is changed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tiknee.post.compare import table5_curves
from tiknee.post.compartments import CompartmentCurves

_COLOURS = {"medial": "tab:blue", "lateral": "tab:red"}


def _sorted(curves: CompartmentCurves) -> CompartmentCurves:
    return curves.select(np.argsort(curves.moment_Nm, kind="stable"))


def _three(ax: Axes, curves: CompartmentCurves, attr: str, compartment: str) -> None:
    """Measured, paper FE and tiknee curves of one attribute on one axis."""
    colour = _COLOURS[compartment]
    exp, fe, tk = (_sorted(c) for c in (table5_curves("exp"), table5_curves("fe"), curves))
    ax.plot(exp.moment_Nm, getattr(exp, attr), "o", ms=4, mfc="none", color=colour,
            label=f"{compartment}, measured")
    ax.plot(fe.moment_Nm, getattr(fe, attr), "--", color=colour, label=f"{compartment}, paper FE")
    ax.plot(tk.moment_Nm, getattr(tk, attr), "-", marker=".", color=colour, lw=2,
            label=f"{compartment}, {curves.label}")


def _finish(ax: Axes, ylabel: str) -> None:
    ax.set_xlabel("moment (N m): valgus < 0 < varus")
    ax.set_ylabel(ylabel)
    ax.set_xlim(-16, 16)
    ax.axvline(0.0, color="0.8", lw=0.8, zorder=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center")


def _save(fig: Figure, out_png: str | Path) -> Path:
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(out, dpi=130)
    return out


def plot_normalised(curves: CompartmentCurves, out_png: str | Path) -> Path:
    """Figure 11: normalised peak pressure (a) and normalised force (b) vs moment.

    Parameters
    ----------
    curves
        tiknee's compartment curves (normalised over its own states).
    out_png
        PNG file to write (folders are created).

    Returns
    -------
    pathlib.Path
        The PNG written.
    """
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax_p, ax_f = fig.subplots(1, 2)
    for compartment in ("medial", "lateral"):
        _three(ax_p, curves, f"{compartment}_peak_pressure_norm", compartment)
        _three(ax_f, curves, f"{compartment}_force_norm", compartment)
    ax_p.set_title("(a) normalised peak pressure")
    ax_f.set_title("(b) normalised force")
    _finish(ax_p, "peak pressure / its maximum")
    _finish(ax_f, "force / its maximum")
    for ax in (ax_p, ax_f):
        ax.set_ylim(-0.05, 1.3)
    return _save(fig, out_png)


def plot_share(curves: CompartmentCurves, out_png: str | Path) -> Path:
    """Figure 12: medial and lateral force as % of their total vs moment.

    Parameters
    ----------
    curves
        tiknee's compartment curves.
    out_png
        PNG file to write (folders are created).

    Returns
    -------
    pathlib.Path
        The PNG written.
    """
    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    ax = fig.subplots()
    for compartment in ("medial", "lateral"):
        _three(ax, curves, f"{compartment}_share", compartment)
    ax.set_title("compartment force, % of medial + lateral")
    _finish(ax, "force share (%)")
    ax.set_ylim(-5, 130)
    return _save(fig, out_png)
