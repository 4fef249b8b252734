"""Mesh sensitivity of the knee's peak contact pressure, in the manner of Mootanah et al. 2014, Table 1.

Physics: the main job's knee and loads (:mod:`scenarios.mootanah2014`), solved at the states
given by ``--moments`` (default: the 374 N axial load alone, 0 N m) with the cartilage and
meniscus element size 2, 1.5, 1 and 0.75 mm (the paper's Cases 5, 4, 3 and its femoral
reference size). Reported per size: the element counts of femoral cartilage, tibial cartilage
and menisci, the peak tibial contact pressure of each compartment and the change of the
largest peak against the finest mesh, as the paper's Table 1 does.

Output: OUT/<size>/run.h5 per size, OUT/mesh_sensitivity.json and OUT/mesh_sensitivity.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

SIZES = (2.0, 1.5, 1.0, 0.75)


def build(sizes=SIZES, moments=(0.0,)):
    """The scenarios of the study (one per element size)."""
    from tiknee.knee.sweep import SweepScenario

    return [SweepScenario(name="mesh_sensitivity", element_size=float(h), moments_nm=tuple(moments)) for h in sizes]


def summarise(runs: dict[float, Path]) -> list[dict]:
    """Rows of the table from the run files (no Taichi)."""
    from tiknee.io import RunFile
    from tiknee.post import compartment_curves

    rows = []
    for h, path in runs.items():
        with RunFile(path) as r:
            c = compartment_curves(r)
            n = {k: int(len(cells)) for k, (_, cells) in r.parts.items()}
            steps = [r.state_attrs(i)["n_steps"] for i in range(r.n_states)]
            wall = sum(r.state_attrs(i)["wall_s"] for i in range(r.n_states))
        rows.append({"element_size_mm": h, "femoral_cartilage": n["femoral_cartilage"],
                     "tibial_cartilage": n["medial_tibial_cartilage"] + n["lateral_tibial_cartilage"],
                     "menisci": n["medial_meniscus"] + n["lateral_meniscus"],
                     "moments_Nm": [float(m) for m in c.moment_Nm],
                     "medial_peak_MPa": [float(p) for p in c.medial_peak_pressure],
                     "lateral_peak_MPa": [float(p) for p in c.lateral_peak_pressure],
                     "max_peak_MPa": float(max(c.medial_peak_pressure.max(), c.lateral_peak_pressure.max())),
                     "steps": steps, "wall_s": wall})
    finest = min(rows, key=lambda r: r["element_size_mm"])["max_peak_MPa"]
    for r in rows:
        r["change_vs_finest_pct"] = 100.0 * (r["max_peak_MPa"] - finest) / finest
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| element size (mm) | femoral cartilage | tibial cartilage | menisci | max peak pressure (MPa) | "
             "change vs finest (%) | steps | wall s |", "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: -r["element_size_mm"]):
        lines.append(f"| {r['element_size_mm']:g} | {r['femoral_cartilage']} | {r['tibial_cartilage']} | "
                     f"{r['menisci']} | {r['max_peak_MPa']:.3f} | {r['change_vs_finest_pct']:+.2f} | "
                     f"{sum(r['steps'])} | {r['wall_s']:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="output/mesh_sensitivity")
    p.add_argument("--sizes", default=",".join(f"{h:g}" for h in SIZES))
    p.add_argument("--moments", default="0")
    p.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    args = p.parse_args(argv)
    from tiknee.runtime import init_taichi
    from tiknee.knee.sweep import run_sweep

    meta = {"backend": args.backend, "arch": init_taichi(args.backend), "precision": "f64"}
    out = Path(args.out)
    sizes = [float(h) for h in args.sizes.split(",")]
    runs = {}
    for sc in build(sizes, [float(m) for m in args.moments.split(",")]):
        t = time.perf_counter()
        path = run_sweep(sc, out / f"h{sc.element_size:g}" / "run.h5", progress=False, metadata=meta)
        print(f"element size {sc.element_size:g} mm: {time.perf_counter() - t:.0f} s", flush=True)
        runs[sc.element_size] = path
    rows = summarise(runs)
    (out / "mesh_sensitivity.json").write_text(json.dumps(rows, indent=2))
    md = "# Mesh sensitivity (Mootanah et al. 2014, Table 1 style)\n\n" + table(rows) + "\n"
    (out / "mesh_sensitivity.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
