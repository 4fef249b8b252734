"""Synthetic "measured" data with a hidden effect, for testing the diagnosis.

:func:`draw` picks a mechanism's parameter values with a seeded generator inside the prior
range: on a side of the off value chosen at random (weighted by its width), between 35 % and
95 % of the way from the off value to that side's end, so the hidden effect is one the data can
show, and never the range's centre or a round number (an integer or a half: redrawn).
:func:`generate` runs the simulator with the mechanisms at those values (or an effect outside
the catalogue: ``moment_scale``, a robot that applies that fraction of the nominal moments),
records it through the virtual sensor (the ideal one unless ``sensor`` is among the hidden
mechanisms), adds seeded noise from the noise model (clipped at 0) and writes a CSV with the
columns of ``tiknee/data/mootanah2014_table5.csv``. The diagnosis receives that CSV and the
baseline scenario only.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .measured import COLUMN_OF, CURVES
from .mechanisms import CATALOGUE, apply, is_round


def draw(mechanism: str, baseline, rng: np.random.Generator) -> dict:
    """Hidden values ``"mechanism.parameter" -> value`` of one catalogue mechanism."""
    mech = CATALOGUE[mechanism]
    out = {}
    for p, key in zip(mech.parameters, mech.names):
        off = p.off(baseline)
        sides = [(end, abs(end - off)) for end in (p.low, p.high) if abs(end - off) > 0]
        widths = np.array([w for _, w in sides])
        while True:
            end, _ = sides[int(rng.choice(len(sides), p=widths / widths.sum()))]
            v = off + rng.uniform(0.35, 0.95) * (end - off)
            if not is_round(v) and abs(v - 0.5 * (p.low + p.high)) > 0.02 * p.width:
                break
        out[key] = float(round(v, 4))
    return out


def generate(baseline, hidden: dict, evaluator, noise, seed: int, out_csv: str | Path, *,
             moment_scale: float | None = None) -> Path:
    """Write the CSV of ``baseline`` with the hidden values (``"mechanism.parameter" -> value``)
    and/or the robot's ``moment_scale``; ``evaluator`` runs the simulator."""
    names = sorted({k.split(".")[0] for k in hidden})
    scenario, sensor = apply(baseline, [CATALOGUE[n] for n in names], hidden)
    nominal = np.asarray(scenario.moments_nm, float)
    if moment_scale is not None:
        scenario = dataclasses.replace(scenario, moments_nm=tuple(float(m * moment_scale) for m in nominal))
    status = evaluator.ensure([scenario])
    if status[0]:
        raise RuntimeError(f"the synthetic data's sweep failed: {status[0]}")
    curves = evaluator.curves(scenario, sensor)
    rng = np.random.default_rng(seed)
    lines = ["moment_Nm," + ",".join(COLUMN_OF[c] for c in CURVES)]
    noisy = {c: np.clip(curves[c] + rng.normal(0.0, noise.sigma(c, curves[c])), 0.0, None) for c in CURVES}
    for i, m in enumerate(nominal):
        lines.append(f"{m:g}," + ",".join(f"{noisy[c][i]:.6g}" for c in CURVES))
    out = Path(out_csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out
