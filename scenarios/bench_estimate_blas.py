"""The largest-frequency estimate with BLAS on one thread and on its default threads, alternating.

Builds the bonded layer of ``scenarios/verify_hertz.py --layer`` (St Venant-Kirchhoff, nu 0.45,
H8R, 6-times mass scaling) once, then estimates its scaled model's largest frequency
(``Model._max_frequency``, ARPACK to 1e-4) in rounds, each round once with
``tiknee.solver.timestep.one_blas_thread`` as it is and once with it replaced by a no-op, in one
process, so that both see the same hour. Prints each estimate's seconds and omega, and writes
OUT/bench_estimate_blas.json.

Run: python scenarios/bench_estimate_blas.py [--h-min 0.11] [--rounds 4] [--out output/bench_estimate_blas]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(h_min: float = 0.11, rounds: int = 4) -> dict:
    """The alternating estimates on the layer of element size ``h_min`` (Taichi initialised)."""
    sys.path.insert(0, str(HERE))
    import verify_hertz

    from tiknee.solver import timestep
    from tiknee.solver.state import ForceBuffers

    mesh, model, _ = verify_hertz.build(h_min=h_min, layer=2.0, nu=0.45, law="svk", formulation="h8r")
    buffers = ForceBuffers(model)
    limited = timestep.one_blas_thread
    record = {"elements": mesh.n_elements, "h_min": h_min, "one_thread": [], "default_threads": [], "omega": {}}
    try:
        for r in range(rounds):
            for key, ctx in (("one_thread", limited), ("default_threads", contextlib.nullcontext)):
                timestep.one_blas_thread = ctx
                t = time.perf_counter()
                omega, _ = model._max_frequency(model.node_mass_np, model.node_free_np, buffers)
                record[key].append(time.perf_counter() - t)
                record["omega"][key] = omega
                print(f"round {r + 1}: {key}: {record[key][-1]:.3f} s, omega {omega!r} rad/s", flush=True)
    finally:
        timestep.one_blas_thread = limited
    return record


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h-min", type=float, default=0.11, help="element size under the contact, mm (0.11: 95 362)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="output/bench_estimate_blas")
    args = ap.parse_args(argv)
    from tiknee.runtime import init_taichi

    init_taichi("cpu", cpu_max_num_threads=args.threads)
    record = run(args.h_min, args.rounds) | {"threads": args.threads}
    for key in ("one_thread", "default_threads"):
        print(f"{key}: median {statistics.median(record[key]):.3f} s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_estimate_blas.json").write_text(json.dumps(record, indent=2))
    return record


if __name__ == "__main__":
    main()
