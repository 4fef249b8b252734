"""Element-update throughput of the Taichi element kernels, against this machine's memory bandwidth.

Physics: none is solved. Each case is a structured box of unit cells (1 mm) meshed with linear
tetrahedra (T4, ``box_tet``, 6 per cell), F-bar hexahedra (H8, ``box_hex``) or uniform-strain
hexahedra with hourglass control (H8R, the same mesh, ``tiknee.solver.hex8r``), one material, and
a small random displacement field: every component uniform in +-1/2 * 1e-3 mm, so neighbouring
nodes differ by at most 1e-3 mm over 1 mm (strain ~1e-3). Nothing is fixed or loaded.

One *element update* is what an explicit step spends per element on internal forces: the element
kernel (``ElementGroup.compute_forces``: gather u, F, PK1, nodal forces into the element's slots)
plus its share of the deterministic node gather (``tiknee.solver.kernels.nodal_sum`` over the
node -> slot CSR built as in ``Model._build_slots``). Rate = n_elem / median wall time of one
update (force kernel + gather, ``ti.sync()`` before each clock read), over up to ``--reps``
repetitions after one warm-up (compile) call; large cases stop after ``--budget`` seconds of
timing, but never below ``MIN_REPS`` repetitions (the count used is in the table). The table also
gives the best repetition's rate ("best/s"), which other processes on the machine disturb less.

Materials (the rate hardly depends on the constants): NeoHookean and StVenantKirchhoff with
E = 10 MPa, nu = 0.3, density 1e-9 tonne/mm^3 (round soft-tissue-like values, no source);
TransverselyIsotropic with its defaults (the meniscus of Mootanah et al. 2014, Table 3, per
``tiknee.materials.trans_iso``), fibres circumferential about a z axis through (-1, -1, 0) mm,
outside the box so that no centroid lies on it.

Numbering: each box is timed in its generator's order (nodes and cells row by row, x fastest)
and renumbered by ``tiknee.mesh.locality_order`` (nodes along a Morton curve, elements by their
lowest node), the order a large imported mesh should be given before a run; ``--order`` picks
one. Both orders load the same displacement field (drawn in the generator's numbering and carried
over), and the second order's nodal forces are compared with the first's ("vs 1st order":
rounding only, the gather sums in another order).

Sizes: about 1e3, 1e4, 1e5, 1e6 elements (near-cubic boxes, see :func:`box_shape`); ``--quick``
runs 1e3-1e5 only. Each precision (float32, float64 as Taichi ``default_fp``) runs in its own
process, since ``ti.init`` resets the runtime: the script re-executes itself with ``--precision``.

Determinism: the update is run ``N_REPEAT`` (5) times and the nodal forces compared bitwise with the
first ("identical"). For T4 neo-Hookean, the alternative float-atomic scatter (one kernel: the
same element maths, then ``f[node] += f_e`` atomically, after zeroing f) is timed the same way
and its results compared bitwise over ``N_REPEAT_ATOMIC`` (20) runs, and with the gather's.

Memory bandwidth: a Taichi triad a[i] = b[i] + s c[i] over ``TRIAD_N`` float64 (whatever the
precision of the run), bytes = 3 x 8 x n per pass (write-allocate traffic not counted), best of
``TRIAD_PASSES`` passes after a warm-up, measured at the start of each precision's run (used for
"frac BW") and again at its end (a check: a virtual machine's bandwidth varies with its neighbours).

Bytes per element update (counting rule): every array entry the update touches, counted once per
element as the kernels issue the accesses, with no credit for cache reuse between neighbouring
elements, except the two node-ordered streams of the gather (adj_start, and the nodal force
write), which are counted once per node and divided by n_elem. With k nodes per element,
p = 4 or 8 bytes per real and 4-byte ints:
  connectivity 4k; the per-element entries of the reference arrays in ``ElementGroup.data``, read
  from the group's ``DEVICE_FIELDS`` (at the time of writing T4: Dm_inv, vol = 10p; H8: Jinv,
  wdet = 80p; H8R: B, hx, vol, hg = 38p; the 64 dN/dxi vectors and the material parameters are shared by all
  elements and counted 0) plus the fibre axis (3p) for TransverselyIsotropic;
  gathered nodal displacements 3pk; slot write + read 2 x 3pk; adjacency read 4k + 4 (n_nodes+1)/n_elem;
  nodal force write 3p n_nodes/n_elem.
Like the triad's, this count leaves out write-allocate reads. The "frac BW" column is
bytes/update x rate / triad bandwidth: above 1 means the working set was served from cache.

Load and version: each row gives the mean number of cores that other processes used while it was
timed ("other", from ``tiknee.bench.env.OtherLoad``); the JSON's meta records the commit and a hash of any
uncommitted tiknee edits (``tiknee.bench.env.code_version``).

Target (issue): at >= 1e5 elements, >= 2.5e7 T4 neo-Hookean element updates per second on the
2-core CPU; checked per precision and per order.

Run: ``python scenarios/bench_elements.py [--quick] [--order both|locality|generator] [--arch cpu|cuda]
[--out output/bench_elements/]``.
Writes ``bench_elements.json`` (both precisions) and ``bench_elements_<f32|f64>.json`` (each).
"""


import argparse  # no "from __future__ import annotations": Taichi reads the kernel annotations as objects
import gc
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import taichi as ti

from tiknee.bench.elements import CELLS, MATERIALS, MIN_REPS, Case, build, make_mesh, timed, update
from tiknee.bench.env import OtherLoad, code_version
from tiknee.materials import NeoHookean
from tiknee.solver.element_funcs import param_vector
from tiknee.solver.kernels import nodal_sum
from tiknee.solver.types import INT_2D, MAT3, REAL, VEC3

SIZES = (1_000, 10_000, 100_000, 1_000_000)
QUICK_SIZES = (1_000, 10_000, 100_000)
ORDERS = ("locality", "generator")  # numberings timed by default (see make_mesh)
N_REPEAT = 5  # runs of the gather update compared bitwise
N_REPEAT_ATOMIC = 20  # runs of the atomic scatter compared bitwise (its order changes only now and then)
TRIAD_N = 20_000_000
TRIAD_PASSES = 10
TARGET_RATE = 2.5e7
TARGET_MIN_ELEM = 100_000
DISTURBED_CORES = 0.1  # a case timed while other processes used more cores than this is flagged


# --------------------------------------------------------------------------- kernels

_neo_hooke_pk1 = NeoHookean.ti_pk1
F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)


@ti.kernel
def t4_neo_hooke_scatter(conn: INT_2D, Dm_inv: MAT3, vol: REAL, params: REAL, u: VEC3, f: VEC3):
    """T4 neo-Hookean nodal forces added straight to the nodes by float atomics (f zeroed first).

    The same maths as ``tiknee.solver.tet4`` forces, with the slots replaced by atomic adds.
    """
    for e in range(conn.shape[0]):
        u0 = u[conn[e, 0]]
        Du = ti.Matrix.cols([u[conn[e, 1]] - u0, u[conn[e, 2]] - u0, u[conn[e, 3]] - u0])
        F = ti.Matrix.identity(float, 3) + Du @ Dm_inv[e]
        a = ti.Vector([1.0, 0.0, 0.0])  # unused by the isotropic law
        H = vol[e] * _neo_hooke_pk1(F, a, param_vector(params, 2)) @ Dm_inv[e].transpose()  # (3, 3)
        f1 = ti.Vector([H[0, 0], H[1, 0], H[2, 0]])
        f2 = ti.Vector([H[0, 1], H[1, 1], H[2, 1]])
        f3 = ti.Vector([H[0, 2], H[1, 2], H[2, 2]])
        ti.atomic_add(f[conn[e, 0]], -(f1 + f2 + f3))
        ti.atomic_add(f[conn[e, 1]], f1)
        ti.atomic_add(f[conn[e, 2]], f2)
        ti.atomic_add(f[conn[e, 3]], f3)


@ti.kernel
def zero_vec3(f: VEC3):
    for i in range(f.shape[0]):
        f[i] = ti.Vector([0.0, 0.0, 0.0])


@ti.kernel
def triad(a: F64, b: F64, c: F64, s: ti.f64):
    for i in range(a.shape[0]):
        a[i] = b[i] + s * c[i]


# --------------------------------------------------------------------------- cases


def scatter(case: Case) -> None:
    g = case.group
    zero_vec3(case.f)
    t4_neo_hooke_scatter(g.conn, g.data[0], g.data[1], g.params, case.u, case.f)


def bytes_per_update(case: Case, p: int) -> float:
    """Bytes moved per element update by the counting rule of the module docstring."""
    g, k = case.group, case.group.nodes_per_elem
    # per-element entries of the kernel's reference arrays; the shared dN/dxi table is not per element
    ref = 0
    for arr in g.data:  # the device arrays; their element shapes give the per-element entries
        if arr.shape[0] == g.n_elem:
            ref += int(np.prod(arr.shape[1:], dtype=np.int64)) * int(np.prod(getattr(arr, "element_shape", ()) or (1,)))
    ref += 3 if g.material.needs_fibre else 0
    per_node = (4 * (case.n_nodes + 1) + 3 * p * case.n_nodes) / case.n_elem
    return 4 * k + ref * p + 3 * p * k + 2 * 3 * p * k + 4 * k + per_node


# --------------------------------------------------------------------------- measurement


def repeat_results(run, out, n: int) -> list[bytes]:
    """Raw bytes of ``out`` after each of n runs of ``run``."""
    res = []
    for _ in range(n):
        run()
        ti.sync()
        res.append(out.to_numpy().tobytes())
    return res


def measure_bandwidth(n: int = TRIAD_N, passes: int = TRIAD_PASSES) -> dict:
    arrs = [ti.ndarray(ti.f64, n) for _ in range(3)]
    arrs[1].fill(1.0)
    arrs[2].fill(2.0)
    triad(*arrs, 3.0)
    ti.sync()
    best = np.inf
    for _ in range(passes):
        t0 = time.perf_counter()
        triad(*arrs, 3.0)
        ti.sync()
        best = min(best, time.perf_counter() - t0)
    del arrs
    return {"n": n, "passes": passes, "best_s": best, "bytes_per_pass": 24 * n, "GB_per_s": 24 * n / best / 1e9}


def run_case(case: Case, p: int, reps: int, budget_s: float, bw: float) -> dict:
    load = OtherLoad()
    t_force, t_gather = timed((lambda: case.group.compute_forces(case.u, case.slot),
                               lambda: nodal_sum(case.slot, case.adj_start, case.adj, case.f)), reps, budget_s)
    t_total = t_force + t_gather
    runs = repeat_results(lambda: update(case), case.f, N_REPEAT)
    f = np.frombuffer(runs[0], dtype=case.dtype)
    rate = case.n_elem / float(np.median(t_total))
    bpu = bytes_per_update(case, p)
    return {"cell": case.cell, "material": case.material, "shape": list(case.shape), "n_elem": case.n_elem,
            "n_nodes": case.n_nodes, "reps": len(t_total), "median_s": float(np.median(t_total)),
            "force_median_s": float(np.median(t_force)), "gather_median_s": float(np.median(t_gather)),
            "rate_per_s": rate, "best_rate_per_s": case.n_elem / float(np.min(t_total)),
            "identical": all(r == runs[0] for r in runs), "repeats_compared": N_REPEAT,
            "bytes_per_update": bpu, "GB_per_s": bpu * rate / 1e9, "frac_bandwidth": bpu * rate / 1e9 / bw,
            "max_abs_force_N": float(np.abs(f).max()), "other_cores": load.report()["other_cores_mean"],
            "skipped": None}


def run_scatter(case: Case, reps: int, budget_s: float, gather_rate: float) -> dict:
    load = OtherLoad()
    t_zero, t_scat = timed((lambda: zero_vec3(case.f),
                            lambda: t4_neo_hooke_scatter(case.group.conn, case.group.data[0], case.group.data[1],
                                                         case.group.params, case.u, case.f)), reps, budget_s)
    t_total = t_zero + t_scat
    runs = repeat_results(lambda: scatter(case), case.f, N_REPEAT_ATOMIC)
    fs = np.frombuffer(runs[0], dtype=case.dtype)
    gathered = repeat_results(lambda: update(case), case.f, 1)[0]
    fg = np.frombuffer(gathered, dtype=case.dtype)
    return {"n_elem": case.n_elem, "reps": len(t_total), "median_s": float(np.median(t_total)),
            "rate_per_s": case.n_elem / float(np.median(t_total)), "gather_rate_per_s": gather_rate,
            "reproducible": all(r == runs[0] for r in runs), "distinct_results": len(set(runs)),
            "repeats_compared": len(runs), "identical_to_gather": gathered == runs[0],
            "max_rel_diff_vs_gather": float(np.abs(fs - fg).max() / max(np.abs(fg).max(), 1e-300)),
            "other_cores": load.report()["other_cores_mean"]}


def fits_in_memory(cell: str, n_target: int) -> bool:
    """Rough host check: H8 reference data (NumPy temporaries included) need ~2 kB per element."""
    need = n_target * (2000 if cell.startswith("H8") else 600)
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return True
    return need < 0.7 * avail


def run_precision(args, precision: str) -> dict:
    """All cases in one precision (Taichi initialised by the caller)."""
    p = 4 if precision == "f32" else 8
    bw = measure_bandwidth()
    print(f"[{precision}] triad bandwidth {bw['GB_per_s']:.2f} GB/s ({bw['n']:.1e} float64, best of {bw['passes']})",
          flush=True)
    bw_gbs = bw["GB_per_s"]  # the start value scales the cases; the end value is a check on it
    sizes = QUICK_SIZES if args.quick else SIZES
    orders = ORDERS if args.order == "both" else (args.order,)
    cases, scatters = [], []
    for cell in CELLS:
        for n_target in SIZES:
            skip = ("--quick" if n_target not in sizes else
                    "memory" if not fits_in_memory(cell, n_target) else None)
            if skip:
                cases += [{"cell": cell, "material": m, "n_target": n_target, "order": o, "skipped": skip}
                          for o in orders for m in MATERIALS]
                continue
            first_f = {}  # material -> nodal forces of the first order, in the generator's numbering
            for order in orders:
                mesh_and_shape = make_mesh(cell, n_target, order)
                for material in MATERIALS:
                    t0 = time.perf_counter()
                    case = build(cell, material, n_target, mesh_and_shape=mesh_and_shape)
                    t_build = time.perf_counter() - t0
                    row = run_case(case, p, args.reps, args.budget, bw_gbs)
                    row.update(n_target=n_target, build_s=t_build, order=order)
                    f = generator_numbering(case, case.f.to_numpy())
                    if material in first_f:  # same field, other numbering: equal to rounding
                        ref = first_f[material]
                        row["max_rel_diff_vs_first_order"] = float(np.abs(f - ref).max()
                                                                   / max(np.abs(ref).max(), 1e-300))
                    else:
                        first_f[material] = f
                    cases.append(row)
                    print(f"[{precision}] {cell} {material:12s} {order:9s} {case.n_elem:>8d} el  "
                          f"{row['rate_per_s']:.3g} upd/s  ({row['reps']} reps, identical {row['identical']})",
                          flush=True)
                    if cell == "T4" and material == "neo_hookean":
                        sc = run_scatter(case, args.reps, args.budget, row["rate_per_s"])
                        sc.update(n_target=n_target, order=order)
                        scatters.append(sc)
                        print(f"[{precision}]    atomic scatter {sc['rate_per_s']:.3g} upd/s, reproducible "
                              f"{sc['reproducible']} ({sc['distinct_results']} distinct of {sc['repeats_compared']})",
                              flush=True)
                    del case
                    gc.collect()
                del mesh_and_shape
                gc.collect()
    bw_end = measure_bandwidth()
    bw["GB_per_s_at_end"] = bw_end["GB_per_s"]
    print(f"[{precision}] triad bandwidth at the end {bw_end['GB_per_s']:.2f} GB/s", flush=True)
    by_order = {}
    for order in orders:
        big = [c for c in cases if c.get("skipped") is None and c["cell"] == "T4" and c["material"] == "neo_hookean"
               and c["order"] == order and c["n_elem"] >= TARGET_MIN_ELEM]
        worst = min((c["rate_per_s"] for c in big), default=None)
        by_order[order] = {"worst_rate_per_s": worst, "met": worst is not None and worst >= TARGET_RATE,
                           "disturbed_sizes": [c["n_elem"] for c in big if (c["other_cores"] or 0.0) > DISTURBED_CORES]}
    return {"precision": precision, "arch_used": str(ti.lang.impl.current_cfg().arch), "bandwidth": bw, "cases": cases,
            "atomic_scatter": scatters,
            "target": {"rate_per_s": TARGET_RATE, "min_elements": TARGET_MIN_ELEM, "by_order": by_order}}


def generator_numbering(case: Case, node_values: np.ndarray) -> np.ndarray:
    """Per-node values of a case carried back to the generator's node numbering."""
    if case.node_order is None:
        return node_values
    out = np.empty_like(node_values)
    out[case.node_order] = node_values
    return out


# --------------------------------------------------------------------------- report


def fmt_other(x) -> str:
    return f"{'n/a':>5s}" if x is None else f"{x:5.2f}"


def table(results: list[dict]) -> str:
    head = (f"{'prec':4s} {'cell':4s} {'material':12s} {'order':9s} {'n_elem':>8s} {'upd/s':>9s} {'force ms':>9s} "
            f"{'gather ms':>9s} {'best/s':>9s} {'reps':>5s} {'identical':>9s} {'B/upd':>6s} {'GB/s':>6s} "
            f"{'frac BW':>7s} {'other':>5s} {'vs 1st order':>12s}")
    lines = [head, "-" * len(head)]
    for res in results:
        for c in res["cases"]:
            if c.get("skipped"):
                lines.append(f"{res['precision']:4s} {c['cell']:4s} {c['material']:12s} {c.get('order', ''):9s} "
                             f"{'~%.0e' % c['n_target']:>8s}"
                             f"  skipped ({c['skipped']})")
                continue
            diff = c.get("max_rel_diff_vs_first_order")
            lines.append(f"{res['precision']:4s} {c['cell']:4s} {c['material']:12s} {c['order']:9s} {c['n_elem']:>8d} "
                         f"{c['rate_per_s']:9.3g} {1e3 * c['force_median_s']:9.3f} {1e3 * c['gather_median_s']:9.3f} "
                         f"{c['best_rate_per_s']:9.3g} {c['reps']:5d} {str(c['identical']):>9s} "
                         f"{c['bytes_per_update']:6.0f} {c['GB_per_s']:6.2f} {c['frac_bandwidth']:7.2f} "
                         f"{fmt_other(c['other_cores'])} {'' if diff is None else f'{diff:12.1e}'}")
    lines += ["", "T4 neo-Hookean: deterministic gather vs float-atomic scatter",
              f"{'prec':4s} {'order':9s} {'n_elem':>8s} {'gather/s':>9s} {'atomic/s':>9s} {'atomic reproducible':>19s} "
              f"{'distinct':>8s} {'max rel diff':>12s} {'other':>5s}"]
    for res in results:
        for s in res["atomic_scatter"]:
            distinct = f"{s['distinct_results']}/{s['repeats_compared']}"
            lines.append(f"{res['precision']:4s} {s['order']:9s} {s['n_elem']:>8d} {s['gather_rate_per_s']:9.3g} "
                         f"{s['rate_per_s']:9.3g} {str(s['reproducible']):>19s} {distinct:>8s} "
                         f"{s['max_rel_diff_vs_gather']:12.2e} "
                         f"{fmt_other(s['other_cores'])}")
    lines += ["", "other = mean number of cores that other processes used while the case was timed "
              f"(timings with other > {DISTURBED_CORES} are disturbed)", ""]
    lines += ["vs 1st order = max |f - f_first| / max |f_first| of the nodal forces against the first order's, "
              "same displacement field (rounding only: the gather sums in another order)", ""]
    for res in results:
        bw, t = res["bandwidth"], res["target"]
        lines.append(f"{res['precision']}: triad bandwidth {bw['GB_per_s']:.2f} GB/s (at the end "
                     f"{bw.get('GB_per_s_at_end', float('nan')):.2f})")
        for order, o in t["by_order"].items():
            worst = "n/a" if o["worst_rate_per_s"] is None else f"{o['worst_rate_per_s']:.3g}"
            lines.append(f"  {order} order: target >= {t['rate_per_s']:.2g} T4 neo-Hookean upd/s at >= "
                         f"{t['min_elements']:.0e} elements: worst {worst} -> {'MET' if o['met'] else 'NOT MET'}"
                         + (f" (other processes disturbed the cases of {o['disturbed_sizes']} elements: rerun "
                            "on a quiet machine)" if o["disturbed_sizes"] else ""))
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("output/bench_elements/"))
    ap.add_argument("--arch", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--precision", choices=("both", "f32", "f64"), default="both",
                    help="'both' re-executes this script once per precision")
    ap.add_argument("--order", choices=("both",) + ORDERS, default="both",
                    help="node and element numbering of the boxes (default: both, locality first)")
    ap.add_argument("--quick", action="store_true", help="sizes 1e3-1e5, fewer repetitions (~1 min)")
    ap.add_argument("--reps", type=int, default=None, help="max timed repetitions per case (default 300, quick 50)")
    ap.add_argument("--budget", type=float, default=None,
                    help="s of timing per case before stopping early (default 3, quick 0.5)")
    ap.add_argument("--no-table", action="store_true", help=argparse.SUPPRESS)  # set for the per-precision children
    args = ap.parse_args(argv)
    args.reps = args.reps or (50 if args.quick else 300)
    args.budget = args.budget if args.budget is not None else (0.5 if args.quick else 3.0)
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    load = OtherLoad()
    if args.precision == "both":
        results = []
        for precision in ("f32", "f64"):
            cmd = [sys.executable, str(Path(__file__).resolve()), "--precision", precision, "--arch", args.arch,
                   "--out", str(args.out), "--reps", str(args.reps), "--budget", str(args.budget),
                   "--order", args.order, "--no-table"]
            subprocess.run(cmd + (["--quick"] if args.quick else []), check=True)
            results.append(json.loads((args.out / f"bench_elements_{precision}.json").read_text())["results"][0])
    else:
        # ERROR level: in float32, from_numpy of tiknee's float64 reference data warns once per array shape
        from tiknee.runtime import init_taichi

        init_taichi(args.arch, args.precision, random_seed=0, log_level=ti.ERROR)
        results = [run_precision(args, args.precision)]
    meta = {"code": code_version(), "other_load": load.report(), "arch": args.arch, "quick": args.quick,
            "order": args.order, "reps_max": args.reps, "budget_s": args.budget,
            "min_reps": MIN_REPS, "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "taichi": ".".join(map(str, ti.__version__)), "wall_s": time.perf_counter() - t0}
    name = "bench_elements.json" if args.precision == "both" else f"bench_elements_{args.precision}.json"
    (args.out / name).write_text(json.dumps({"meta": meta, "results": results}, indent=1))
    if not args.no_table:
        print()
        print(table(results))
        print(f"\nwrote {args.out / name} ({meta['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
