"""Where the main job's time goes: the Mootanah 2014 sweep with every phase timed.

Physics: none beyond the main job's (``tiknee run mootanah2014``; same scenario, same defaults).
The sweep runs with a ``tiknee.solver.profile.PhaseTimer``: per increment each element group's
force kernel, the springs, each contact pass, the nodal gather, the ties, the damping, the rigid
bodies and the node update; per convergence check the energies, the residual test and the time
step check; per state the contact results, the knee outputs, the snapshot and the run-file
write; once the mesh and model build. Each timed call ends with ``ti.sync()``. A phase's first
call is reported apart (it includes Taichi's compilation). What no phase covers is "other".

``--baseline`` first runs the same sweep without the timer, for the profiling overhead (the two
wall times, in one process: compare them, not with other runs on a shared machine).

``--loops parallel`` runs every loop parallel (the choice of ``tiknee.solver.launch`` off), for
its gain; ``--kernel-profiler`` adds Taichi's own device time per kernel (OUT/kernels.txt; it
excludes the Python side of each launch, which the phases include).

Output: OUT/profile.json (rows, wall times, code version, other processes' CPU load) and
OUT/profile.md (the table); the run files OUT/run.h5 (and OUT/baseline.h5).

Run: python scenarios/profile_knee.py [--element-size 1] [--moments 0,1,...] [--baseline]
[--loops auto|parallel|serial] [--kernel-profiler] [--backend cpu|cuda] [--out output/profile_knee]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tiknee.bench.env import OtherLoad, code_version
from tiknee.runtime import init_taichi
from tiknee.knee.sweep import SweepScenario, run_sweep

# Phase groups for the summary: a phase belongs to the first group whose prefix it starts with.
GROUPS = (("internal forces", "internal forces: "), ("contact", "contact: "),
          ("gather, ties, damping, bodies, update", ("gather", "ties", "damping", "rigid bodies", "node update")),
          ("convergence checks", "check: "), ("state ends (outputs, writes)", "step end: "), ("build", "build: "))


def build(element_size: float = 2.5, moments=(0.0, 3.0)) -> SweepScenario:
    """The profiled scenario (tests use a coarse mesh and a few states)."""
    return SweepScenario(element_size=element_size, moments_nm=tuple(float(m) for m in moments))


def group_of(phase: str) -> str:
    for name, prefixes in GROUPS:
        if phase.startswith(prefixes):
            return name
    return "other"


def profile(scenario: SweepScenario, out: Path, baseline: bool = False) -> dict:
    """Run the sweep (after an untimed one if ``baseline``) and return the profile (Taichi initialised)."""
    from tiknee.solver.profile import PhaseTimer

    out.mkdir(parents=True, exist_ok=True)
    result = {"scenario": scenario.as_dict(), "code": code_version()}
    if baseline:
        t0 = time.perf_counter()
        run_sweep(scenario, out / "baseline.h5", progress=False)
        result["baseline_wall_s"] = time.perf_counter() - t0
    timer = PhaseTimer()
    load = OtherLoad()
    t0 = time.perf_counter()
    run_sweep(scenario, out / "run.h5", progress=False, timer=timer)
    wall = time.perf_counter() - t0
    rows = timer.rows(wall)
    groups: dict[str, float] = {}
    for r in rows:
        g = group_of(r["phase"])
        groups[g] = groups.get(g, 0.0) + r["total_s"]
    n_inc = max((r["calls"] for r in rows if r["phase"].startswith("gather")), default=0)
    result.update(wall_s=wall, increments=n_inc, rows=rows,
                  groups={g: {"total_s": t, "share": t / wall} for g, t in groups.items()},
                  compile_and_first_calls_s=sum(r["first_s"] for r in rows),
                  us_per_increment=1e6 * sum(r["later_s"] for r in rows
                                             if group_of(r["phase"]) in ("internal forces", "contact",
                                                                          "gather, ties, damping, bodies, update"))
                  / max(n_inc, 1),
                  other_load=load.report())
    result["table"] = timer.table(wall)
    return result


def markdown(res: dict) -> str:
    lines = [f"# Where the time goes: {res['scenario']['name']}, {res['scenario']['element_size']} mm, "
             f"{len(res['scenario']['moments_nm'])} states", "",
             f"Wall time {res['wall_s']:.1f} s, {res['increments']} increments, "
             f"{res['us_per_increment']:.0f} us per increment in its phases, kernels and launches "
             "(first calls excluded); "
             f"first calls (compilation included) {res['compile_and_first_calls_s']:.1f} s."]
    lines.append(f"Loops: {res.get('loops', 'auto')} (tiknee.solver.launch).")
    if "kernel_profiler_total_s" in res:
        lines.append(f"Taichi's kernel profiler: {res['kernel_profiler_total_s']:.2f} s of device time in kernels "
                     "(OUT/kernels.txt).")
    if "baseline_wall_s" in res:
        lines.append(f"The same sweep without the timer: {res['baseline_wall_s']:.1f} s.")
    lines += ["", "| group | s | share |", "|---|---|---|"]
    for g, v in sorted(res["groups"].items(), key=lambda kv: -kv[1]["total_s"]):
        lines.append(f"| {g} | {v['total_s']:.1f} | {100 * v['share']:.1f} % |")
    lines += ["", "```", res["table"], "```", ""]
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("output/profile_knee"))
    p.add_argument("--element-size", type=float, default=SweepScenario.element_size)
    p.add_argument("--moments", default=None, help="comma-separated N m (default: the main job's 31 states)")
    p.add_argument("--baseline", action="store_true", help="run the sweep untimed first (profiling overhead)")
    p.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--loops", choices=("auto", "parallel", "serial"), default="auto",
                   help="small loops on one thread (auto, tiknee.solver.launch) or all parallel / all serial")
    p.add_argument("--kernel-profiler", action="store_true",
                   help="also Taichi's kernel profiler (device time per kernel) into OUT/kernels.txt")
    p.add_argument("--no-init", action="store_true", help=argparse.SUPPRESS)  # tests: Taichi already initialised
    args = p.parse_args(argv)
    kw = {"element_size": args.element_size}
    if args.moments:
        kw["moments_nm"] = tuple(float(m) for m in args.moments.split(","))
    scenario = SweepScenario(**kw)
    from tiknee.solver import launch

    launch.LOOPS = args.loops
    arch = init_taichi(args.backend, kernel_profiler=args.kernel_profiler) if not args.no_init else None
    res = profile(scenario, args.out, args.baseline)
    res.update(backend=args.backend, arch=arch, loops=args.loops)
    if args.kernel_profiler:
        import contextlib
        import io

        import taichi as ti

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            ti.profiler.print_kernel_profiler_info()
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "kernels.txt").write_text(buf.getvalue())
        res["kernel_profiler_total_s"] = float(ti.profiler.get_kernel_profiler_total_time())
    (args.out / "profile.json").write_text(json.dumps(res, indent=1))
    (args.out / "profile.md").write_text(markdown(res))
    print(markdown(res))
    return res


if __name__ == "__main__":
    main()
