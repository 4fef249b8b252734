"""Creep jumps off, then on (``SweepScenario.creep_jumps``), in one process: increments and answers.

Each case is a knee sweep run twice in a row, first without and then with creep jumps
(:class:`tiknee.solver.creep.CreepJump`), into run files under a temporary folder; the answers
are read back with the post-processor and the run with jumps is compared with the one without
(compartment forces in N, peak pressures relative, medial share in points, lift-off). The cases:

- ``3mm``: the diagnosis tests' knee (3 mm, states 0, +-4, +-8 N m, tolerance 5e-3);
- ``3mm_prestrain``: the same with the collaterals 3 % short (``collateral_prestrain`` 0.03),
  whose 0 N m state creeps for about 13 000 increments without jumps;
- ``3mm_slack``: the collaterals 2 % slack and the cruciates 1 % taut;
- ``2mm_lift``: the 2 mm knee at 0, 4, 8, 9, 10, 11, 12 N m, most of them past lift-off
  (tolerance 2e-3).

``--tol-force`` and ``--max-steps`` override the cases' own (a tighter reference for the
answers: ``--cases 3mm_prestrain --tol-force 1e-3 --max-steps 40000``).

Run: python scenarios/bench_creep_jumps.py [--cases 3mm,3mm_prestrain] [--out output/bench_creep_jumps]
Writes OUT/bench_creep_jumps.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CASES = ("3mm", "3mm_prestrain", "3mm_slack", "2mm_lift")


def scenario(case: str):
    from tiknee.knee.scenario import SweepScenario

    if case.startswith("3mm"):
        s = SweepScenario(element_size=3.0, moments_nm=(0.0, 4.0, 8.0, -4.0, -8.0), max_steps=15_000,
                          tol_force=5e-3)
        strain = {"3mm": {}, "3mm_prestrain": {"collateral_prestrain": 0.03},
                  "3mm_slack": {"collateral_prestrain": -0.02, "cruciate_prestrain": 0.01}}[case]
        mats = dataclasses.replace(s.model.materials, **strain)
        return dataclasses.replace(s, model=dataclasses.replace(s.model, materials=mats))
    if case == "2mm_lift":
        return SweepScenario(element_size=2.0, moments_nm=(0.0, 4.0, 8.0, 9.0, 10.0, 11.0, 12.0))
    raise SystemExit(f"unknown case {case!r}; the cases are {', '.join(CASES)}")


def run_case(case: str, tmp: Path, overrides: dict | None = None) -> dict:
    sys.path.insert(0, str(HERE))
    from bench_sweep_ab import compare, read_run

    from tiknee.io.runfile import RunFile
    from tiknee.knee.sweep import run_sweep

    out = {}
    for jumps in (False, True):
        sc = dataclasses.replace(scenario(case), creep_jumps=jumps, **(overrides or {}))
        path = tmp / f"{case}_{int(jumps)}.h5"
        t = time.perf_counter()
        try:
            run_sweep(sc, path, progress=False)
            error = None
        except Exception as exc:  # a state that does not converge: reported, the other run still compared
            error = f"{type(exc).__name__}: {exc}"
        wall = time.perf_counter() - t
        key = "jumps" if jumps else "plain"
        if error is not None:
            out[key] = {"error": error, "process_s": wall}
            print(f"{case} {key}: {error}", flush=True)
            continue
        run = read_run(path)
        with RunFile(path) as rf:
            attrs = [rf.state_attrs(i) for i in range(rf.n_states)]
        run["creep_jumps"] = [int(a.get("creep_jumps", 0)) for a in attrs]
        run["creep_undone"] = [int(a.get("creep_undone", 0)) for a in attrs]
        run["increments"] = int(sum(run["n_steps"]))
        run["sweep_s"] = wall
        out[key] = run
        print(f"{case} {key}: {run['increments']} increments {run['n_steps']}, jumps kept {run['creep_jumps']}, "
              f"undone {run['creep_undone']}, {wall:.1f} s", flush=True)
    if "error" not in out["plain"] and "error" not in out["jumps"]:
        out["against_plain"] = compare(out["plain"], out["jumps"])
        print(f"{case}: with jumps against without: {json.dumps(out['against_plain'])}", flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tol-force", type=float, default=None, help="the equilibrium tolerance (default: each case's)")
    ap.add_argument("--max-steps", type=int, default=None, help="increments a state may take (default: each case's)")
    ap.add_argument("--out", default="output/bench_creep_jumps")
    args = ap.parse_args(argv)
    from tiknee.runtime import init_taichi

    init_taichi("cpu", cpu_max_num_threads=args.threads)
    from tiknee.bench.env import write_ab_json

    overrides = {k: v for k, v in (("tol_force", args.tol_force), ("max_steps", args.max_steps)) if v is not None}
    with tempfile.TemporaryDirectory(prefix="bench_creep_") as tmp:
        cases = {case: run_case(case, Path(tmp), overrides) for case in args.cases.split(",")}
    write_ab_json(Path(args.out) / "bench_creep_jumps.json", {"threads": args.threads, "overrides": overrides},
                  [HERE.parent], cases=cases)
    return cases


if __name__ == "__main__":
    main()
