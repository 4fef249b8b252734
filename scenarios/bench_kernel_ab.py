"""A/B timing of element force kernels across checkouts, in rounds that alternate between them.

``bench_elements.py`` measures what the speed target asks for (element updates per second on
both cores, with the node gather), but on this shared machine its medians move by more than a
kernel change of 10-20 % between two runs made minutes apart. This script answers the narrower
question "did this change make the kernel faster?": it times only ``ElementGroup.compute_forces``
(no gather) on a fixed number of threads, for each checkout in turn, round after round, each
timing in a fresh process (``ti.init`` cannot be repeated in one), and keeps each round's
*fastest* repetition, which other load can only slow down. Cases that the change leaves
untouched serve as the control: if their times differ between checkouts, so does the machine.

Cases are built by each checkout's own ``tiknee.bench.elements.build`` (same box, same random
displacement field, renumbered by ``locality_order``; checkouts older than that module: their
``scenarios/bench_elements.build``). Timing: that module's ``timed`` (one warm-up call to
compile, then ``--reps`` calls, at least its ``MIN_REPS``, ``ti.sync()`` around each).

    git worktree add /tmp/base <commit>
    python scenarios/bench_kernel_ab.py /tmp/base . --rounds 4 --threads 1

Prints per case and checkout the best and the median over rounds of the per-round best (ns per
element) and the ratio to the first checkout; writes JSON under ``--out`` with every round's
figures, each checkout's commit and whether its tiknee had uncommitted edits, and the CPU time
other processes used during each timing (``tiknee.bench.env.OtherLoad``).
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from tiknee.bench.env import OtherLoad, write_ab_json

# cell, material, elements: the T4 neo-Hookean target case, a hexahedron, and a control
DEFAULT_CASES = ("T4:neo_hookean:100000", "H8:neo_hookean:10000", "T4:st_venant:100000")


def parse_case(text: str) -> tuple[str, str, int]:
    try:
        cell, material, n = text.split(":")
        return cell, material, int(float(n))
    except ValueError:
        raise argparse.ArgumentTypeError(f"case {text!r}: expected CELL:MATERIAL:N, e.g. T4:neo_hookean:1e5")


def child(root: Path, threads: int, cases: list[str], reps: int) -> None:
    """Time the cases with ``root``'s tiknee and print one JSON line: ns per element, per repetition."""
    sys.path[:0] = [str(root), str(root / "scenarios")]
    from tiknee.runtime import init_taichi

    init_taichi("cpu", "f64", cpu_max_num_threads=threads)
    try:
        from tiknee.bench import elements as bench_elements
    except ImportError:  # a checkout from before tiknee.bench: its script held the cases
        import bench_elements

    out = {}
    for text in cases:
        cell, material, n = parse_case(text)
        case = bench_elements.build(cell, material, n)
        n_elem = case.group.n_elem
        ts, _ = bench_elements.timed((lambda: case.group.compute_forces(case.u, case.slot), lambda: None),
                                     reps, budget_s=float("inf"))
        out[text] = {"n_elem": int(n_elem), "ns_per_elem": [1e9 * t / n_elem for t in ts]}
    print(json.dumps(out))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("roots", nargs="*", type=Path, help="checkouts to compare (default: this one)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=100)
    ap.add_argument("--case", dest="cases", action="append", type=str,
                    help=f"CELL:MATERIAL:N, repeatable (default: {', '.join(DEFAULT_CASES)})")
    ap.add_argument("--out", type=Path, default=Path("output/bench_kernel_ab/"))
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    cases = args.cases or list(DEFAULT_CASES)
    for text in cases:
        parse_case(text)
    if args.child is not None:
        child(args.child, args.threads, cases, args.reps)
        return
    roots = [r.resolve() for r in (args.roots or [Path(__file__).resolve().parent.parent])]
    for r in roots:
        if not (r / "scenarios" / "bench_elements.py").is_file() or not (r / "tiknee").is_dir():
            sys.exit(f"{r}: not a tiknee checkout (no tiknee/ or scenarios/bench_elements.py)")

    rounds = []  # rounds[k][i] = {case: {"best_ns", "median_ns", ...}} for root i
    for k in range(args.rounds):
        row = []
        for r in roots:
            cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(r), "--threads",
                   str(args.threads), "--reps", str(args.reps)] + [f"--case={c}" for c in cases]
            load = OtherLoad()
            env = dict(os.environ, PYTHONPATH=str(r))
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
            other = load.report()
            if proc.returncode != 0:
                sys.exit(f"{r}: the timing run failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
            data = json.loads(proc.stdout.strip().splitlines()[-1])
            row.append({c: {"n_elem": d["n_elem"], "best_ns": min(d["ns_per_elem"]),
                            "median_ns": float(np.median(d["ns_per_elem"]))} for c, d in data.items()}
                       | {"_other_cores_mean": other["other_cores_mean"]})
            print(f"round {k + 1}/{args.rounds} {r}: "
                  + ", ".join(f"{c} {row[-1][c]['best_ns']:.1f} ns" for c in cases), flush=True)
        rounds.append(row)

    summary = {}
    lines = [f"{'case':26s} {'checkout':40s} {'best ns':>8s} {'median':>8s} {'ratio':>6s}"]
    for c in cases:
        best = [[rounds[k][i][c]["best_ns"] for k in range(args.rounds)] for i in range(len(roots))]
        summary[c] = []
        for i, r in enumerate(roots):
            b, m = min(best[i]), float(np.median(best[i]))
            ratio = b / min(best[0])
            summary[c].append({"root": str(r), "best_ns": b, "median_of_round_best_ns": m, "ratio_to_first": ratio})
            lines.append(f"{c:26s} {str(r)[-40:]:40s} {b:8.1f} {m:8.1f} {ratio:6.3f}")
    print("\n".join(lines))
    print("best = fastest repetition over all rounds; median = median over rounds of each round's fastest;"
          " ratio = best / first checkout's best")

    meta = {"threads": args.threads, "rounds": args.rounds, "reps": args.reps, "cases": cases}
    write_ab_json(args.out / f"bench_kernel_ab_t{args.threads}.json", meta, roots, summary=summary, rounds=rounds)

if __name__ == "__main__":
    main()
