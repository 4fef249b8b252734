"""What the equilibrium tolerance changes in the knee's compartment forces and peak pressures.

Physics: the main job's knee and loads (:mod:`scenarios.mootanah2014`) at a few moments, solved
twice, with the sweep's tolerance (residual force norm 2e-3 of the load) and a tighter one
(5e-4). Reported per moment and compartment: force and peak pressure at both tolerances and their
difference, the increments taken, and the wall time.

Output: OUT/tolerance_effect.json and OUT/tolerance_effect.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path


def build(element_size: float = 2.0, moments=(0.0, 6.0, -3.0), tolerances=(2e-3, 5e-4)):
    """One scenario per tolerance."""
    from tiknee.knee.sweep import SweepScenario

    base = SweepScenario(name="tolerance_effect", element_size=element_size, moments_nm=tuple(moments))
    return [dataclasses.replace(base, tol_force=t) for t in tolerances]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="output/tolerance_effect")
    p.add_argument("--element-size", type=float, default=2.0)
    p.add_argument("--moments", default="0,6,-3")
    args = p.parse_args(argv)
    from tiknee.runtime import init_taichi
    from tiknee.io import RunFile
    from tiknee.knee.sweep import build as build_knee
    from tiknee.knee.sweep import run_sweep
    from tiknee.post import compartment_curves

    init_taichi("cpu")
    out = Path(args.out)
    scs = build(args.element_size, [float(m) for m in args.moments.split(",")])
    knee = build_knee(scs[0])
    res = {}
    for sc in scs:
        path = run_sweep(sc, out / f"tol{sc.tol_force:g}.h5", progress=False, knee=knee)
        with RunFile(path) as r:
            c = compartment_curves(r)
            steps = [int(r.state_attrs(i)["n_steps"]) for i in range(r.n_states)]
            wall = [float(r.state_attrs(i)["wall_s"]) for i in range(r.n_states)]
        res[sc.tol_force] = {"moment_Nm": [float(m) for m in c.moment_Nm],
                             "medial_force": [float(v) for v in c.medial_force],
                             "lateral_force": [float(v) for v in c.lateral_force],
                             "medial_peak": [float(v) for v in c.medial_peak_pressure],
                             "lateral_peak": [float(v) for v in c.lateral_peak_pressure],
                             "steps": steps, "wall_s": wall}
    (out / "tolerance_effect.json").write_text(json.dumps({str(k): v for k, v in res.items()}, indent=2))
    loose, tight = (res[sc.tol_force] for sc in scs)
    lines = [f"# Tolerance effect (element size {args.element_size:g} mm)", "",
             f"| moment N m | quantity | tol {scs[0].tol_force:g} | tol {scs[1].tol_force:g} | difference |",
             "|---|---|---|---|---|"]
    for i, m in enumerate(loose["moment_Nm"]):
        for q, unit in (("medial_force", "N"), ("lateral_force", "N"), ("medial_peak", "MPa"), ("lateral_peak", "MPa")):
            a, b = loose[q][i], tight[q][i]
            lines.append(f"| {m:g} | {q} ({unit}) | {a:.3f} | {b:.3f} | {a - b:+.3f} |")
        lines.append(f"| {m:g} | increments | {loose['steps'][i]} | {tight['steps'][i]} | |")
    (out / "tolerance_effect.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
