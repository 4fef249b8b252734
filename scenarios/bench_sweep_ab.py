"""A/B timing of the main job's sweep across checkouts, in rounds that alternate between them.

Each round runs the knee sweep (the mootanah2014 scenario: by default its 31 states at the
default 1 mm mesh) once per checkout, each in a fresh process with that checkout's own tiknee,
and records the build time, each state's solving time (``wall_s``) and increments, and the whole
process's time. The ratio of two checkouts' solving times in one round is what counts: on this
shared machine absolute times move by up to 2x from hour to hour, and alternating rounds expose
both checkouts to the same hour. The answers are compared too, with this checkout's
post-processor on every run file: compartment forces (N), peak pressures (relative), medial
share (points) and lift-off moments, each checkout's run against the first's.

    git worktree add /tmp/base <commit>
    python scenarios/bench_sweep_ab.py /tmp/base . --rounds 1
    python scenarios/bench_sweep_ab.py /tmp/base . --element-size 3 --moments 0,4,8,-4,-8 --tol-force 5e-3
    python scenarios/bench_sweep_ab.py /tmp/base . . --jobs 1,1,2     # this checkout serial and side by side

The solving time compared is the sweep's elapsed time less its build (``solve_s``: its states,
outputs and writes; with ``--jobs`` above 1, the branches side by side in as many processes);
``states_s`` is the sum of the states' own solving times, from which the time per increment is
taken.

Writes ``--out``/bench_sweep_ab_<h>mm.json with every round's figures, each checkout's commit and
whether its tiknee had uncommitted edits, and the CPU time other processes used meanwhile
(``tiknee.bench.env.OtherLoad``).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def child(root: Path, path: Path, threads: int, element_size: float, moments: str | None,
          tol_force: float | None, precision: str = "f64", jobs: int = 1) -> None:
    """Run the sweep with ``root``'s tiknee into ``path``, ``jobs`` processes side by side on
    ``threads // jobs`` threads each; print one JSON line of timings (``sweep_s``: the sweep's
    elapsed time less its build, the states' solving, outputs and writes)."""
    t0 = time.perf_counter()
    sys.path[:0] = [str(root)]
    from tiknee.runtime import init_taichi

    init_taichi("cpu", precision, cpu_max_num_threads=max(1, threads // jobs))
    from tiknee.knee import sweep
    from tiknee.knee.scenario import SweepScenario

    kw = {"element_size": element_size}
    if moments:
        kw["moments_nm"] = tuple(float(m) for m in moments.split(","))
    if tol_force is not None:
        kw["tol_force"] = tol_force
    build, timed = sweep.build, {}

    def timed_build(scenario):
        t = time.perf_counter()
        knee = build(scenario)
        timed["build_s"] = time.perf_counter() - t
        return knee

    sweep.build = timed_build
    t_sweep = time.perf_counter()
    sweep.run_sweep(SweepScenario(**kw), path, resume=False, progress=False,
                    metadata={"backend": "cpu", "precision": precision}, **({"jobs": jobs} if jobs > 1 else {}))
    sweep_s = time.perf_counter() - t_sweep - timed["build_s"]
    print(json.dumps(timed | {"process_s": time.perf_counter() - t0, "sweep_s": sweep_s, "jobs": jobs}))


def read_run(path: Path) -> dict:
    """Per state solving time and increments, and the compartment curves (this checkout's reader)."""
    from tiknee.io.runfile import RunFile
    from tiknee.post.compartments import compartment_curves
    from tiknee.post.compare import lift_off_moment

    with RunFile(path) as run:
        attrs = [run.state_attrs(i) for i in range(run.n_states)]
        c = compartment_curves(run)
    wall = [float(a["wall_s"]) for a in attrs]
    steps = [int(a["n_steps"]) for a in attrs]
    out = {"wall_s": wall, "n_steps": steps, "moment_Nm": c.moment_Nm.tolist()}
    for k in ("medial_force", "lateral_force", "medial_peak_pressure", "lateral_peak_pressure", "medial_share"):
        out[k] = getattr(c, k).tolist()
    lift = [lift_off_moment(c.moment_Nm, force, c.axial_N, side=side)
            for side, force in (("varus", c.lateral_force), ("valgus", c.medial_force))]
    out["lift_off_Nm"] = [float("nan") if x is None else float(x) for x in lift]
    return out


def compare(a: dict, b: dict) -> dict:
    """b's answers against a's: largest force difference (N), peak-pressure difference (relative
    to a's, where a's is above 0.1 MPa), medial-share difference (points), lift-off differences."""
    d = {}
    for k in ("medial_force", "lateral_force"):
        d[f"{k}_max_abs_N"] = float(np.max(np.abs(np.subtract(b[k], a[k]))))
    for k in ("medial_peak_pressure", "lateral_peak_pressure"):
        x, y = np.asarray(a[k]), np.asarray(b[k])
        ok = x > 0.1
        d[f"{k}_max_rel"] = float(np.max(np.abs(y[ok] - x[ok]) / x[ok])) if ok.any() else 0.0
    d["medial_share_max_abs_pt"] = float(np.nanmax(np.abs(np.subtract(b["medial_share"], a["medial_share"]))))
    d["lift_off_diff_Nm"] = [float(y - x) for x, y in zip(a["lift_off_Nm"], b["lift_off_Nm"])]
    return d


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("roots", nargs="*", type=Path, help="checkouts to compare (default: this one)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2,
                    help="CPU threads in all (each of --jobs processes: threads / jobs)")
    ap.add_argument("--jobs", type=str, default="1",
                    help="processes side by side, one number for every checkout or one each, comma separated "
                         "(a checkout may be named twice with different jobs)")
    ap.add_argument("--element-size", type=float, default=1.0)
    ap.add_argument("--moments", type=str, default=None, help="N m, comma separated (default: the scenario's 31)")
    ap.add_argument("--tol-force", type=float, default=None, help="the equilibrium tolerance (default: the scenario's)")
    ap.add_argument("--precision", choices=("f64", "f32"), default="f64")
    ap.add_argument("--out", type=Path, default=Path("output/bench_sweep_ab/"))
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--run-file", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        child(args.child, args.run_file, args.threads, args.element_size, args.moments, args.tol_force,
              args.precision, int(args.jobs))
        return
    from tiknee.bench.env import OtherLoad, write_ab_json  # the parent's (a child's path starts with its checkout)

    roots = [r.resolve() for r in (args.roots or [Path(__file__).resolve().parent.parent])]
    for r in roots:
        if not (r / "tiknee" / "knee" / "sweep.py").is_file():
            sys.exit(f"{r}: not a tiknee checkout (no tiknee/knee/sweep.py)")
    jobs = [int(j) for j in args.jobs.split(",")]
    jobs = jobs * len(roots) if len(jobs) == 1 else jobs
    if len(jobs) != len(roots) or min(jobs) < 1:
        sys.exit(f"--jobs {args.jobs}: expected one number >= 1, or one for each of the {len(roots)} checkouts")
    labels = [f"{r} jobs={j}" for r, j in zip(roots, jobs)]

    rounds = []
    with tempfile.TemporaryDirectory(prefix="bench_sweep_ab_") as tmp:
        for k in range(args.rounds):
            row = []
            for i, r in enumerate(roots):
                path = Path(tmp) / f"r{k}_{i}.h5"
                cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(r), "--run-file", str(path),
                       "--threads", str(args.threads), "--element-size", str(args.element_size),
                       "--precision", args.precision, "--jobs", str(jobs[i])]
                cmd += ["--moments", args.moments] if args.moments else []
                cmd += ["--tol-force", str(args.tol_force)] if args.tol_force is not None else []
                load = OtherLoad()
                proc = subprocess.run(cmd, capture_output=True, text=True,
                                      env=dict(os.environ, PYTHONPATH=str(r)))
                other = load.report()
                if proc.returncode != 0:
                    sys.exit(f"{r}: the sweep failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
                timing = json.loads(proc.stdout.strip().splitlines()[-1])
                run = read_run(path)
                entry = timing | run | {"states_s": float(np.sum(run["wall_s"])), "solve_s": timing["sweep_s"],
                                        "increments": int(np.sum(run["n_steps"])),
                                        "other_cores_mean": other["other_cores_mean"]}
                entry["ms_per_increment"] = 1e3 * entry["states_s"] / entry["increments"]
                if i:
                    entry["against_first"] = compare(row[0], entry)
                row.append(entry)
                print(f"round {k + 1}/{args.rounds} {labels[i]}: solve {entry['solve_s']:.1f} s (states "
                      f"{entry['states_s']:.1f} s), {entry['increments']} "
                      f"increments ({entry['ms_per_increment']:.2f} ms each), build {entry['build_s']:.1f} s, "
                      f"process {entry['process_s']:.1f} s", flush=True)
            rounds.append(row)

    lines = [f"{'checkout':48s} {'solve s':>8s} {'ratio':>6s} {'increments':>10s} {'ms/incr':>8s} {'build s':>8s}"]
    summary = []
    for i, r in enumerate(roots):
        solve = [rounds[k][i]["solve_s"] for k in range(args.rounds)]
        ratio = [rounds[k][0]["solve_s"] / rounds[k][i]["solve_s"] for k in range(args.rounds)]
        last = rounds[-1][i]
        summary.append({"root": str(r), "jobs": jobs[i], "solve_s": solve,
                        "states_s": [rounds[k][i]["states_s"] for k in range(args.rounds)],
                        "speed_up_against_first": ratio,
                        "increments": last["increments"], "ms_per_increment": last["ms_per_increment"],
                        "build_s": last["build_s"], "against_first": last.get("against_first")})
        lines.append(f"{labels[i][-48:]:48s} {np.median(solve):8.1f} {np.median(ratio):6.2f} {last['increments']:10d} "
                     f"{last['ms_per_increment']:8.2f} {last['build_s']:8.1f}")
    print("\n".join(lines))
    for s in summary[1:]:
        print(f"{s['root']} against the first: {json.dumps(s['against_first'])}")
    meta = {"threads": args.threads, "jobs": jobs, "precision": args.precision, "rounds": args.rounds,
            "element_size": args.element_size, "moments": args.moments, "tol_force": args.tol_force}
    write_ab_json(args.out / f"bench_sweep_ab_{args.element_size:g}mm_{args.precision}.json", meta, roots,
                  summary=summary, rounds=rounds)

if __name__ == "__main__":
    main()
