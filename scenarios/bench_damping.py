"""Dynamic-relaxation damping schemes: steps to converge for a loaded cube, against the best fixed damping.

Physics: a 10 mm cube of St Venant-Kirchhoff material (E = 10 MPa, nu = 0.3, density 1e-9
tonne/mm^3: round soft-tissue-like values, no source), meshed with n x n x n F-bar hexahedra
(n = 4, 8, 16), base ``zmin`` fixed in x, y, z, and a uniform dead traction of 0.05 MPa pressing
on ``zmax`` (-z), lumped by tributary area: about 0.5 % axial strain, so the response is nearly
linear. One load step, ramped over ``RAMP_STEPS`` = 50 increments (short, so that most of the count
is relaxation; every count includes them, the "relax" ratios leave them out), then held until the
solver's equilibrium test passes
(``tol_force`` = 1e-6 on the residual norm relative to the force scale, ``tol_disp`` = 1e-6 on the
displacement change over ``check_every`` = 10 increments relative to the largest displacement).
Every scheme runs at the model's time step (0.9 x 2 / omega_max) with the same LoadStep.

Schemes compared (``tiknee.solver.damping``): AdaptiveDamping (the default; c = 2 omega0 from a
Rayleigh quotient of the motion, Underwood 1983), KineticDamping (Cundall 1976; Topping and Khan
1996), and FixedDamping at the c that minimises the steps for that mesh. For mass-proportional
damping the lowest mode is critically damped at c = 2 omega_min and the slowest decay rate of all
modes is then largest, so the search starts from that theory value. The pressure is symmetric,
though, and excites no sway or torsion mode, so the slowest mode that matters is the lowest one the
load excites (omega_load, reported beside omega_min). omega_min, omega_load (and omega_max, to
check the model's power iteration) come from ``scipy.sparse.linalg.eigsh`` on
M^-1/2 K M^-1/2 over the free DOFs, K and the lumped M from the independent small-strain reference
(``tiknee.verify.linear_reference.stiffness_matrix``, B-bar H8 = the F-bar element at small strain,
and ``lumped_mass``). The optimum is bracketed on log c by factors of ``BRACKET`` around the theory
value, then refined by golden-section search on log c; steps come in multiples of
``check_every``, so the function is piecewise constant and the smallest evaluated count is kept.
Candidates that need more than ``SEARCH_CAP`` x the theory value's steps are stopped (they cannot
be the optimum) and recorded as not converged.

The solver may shorten its time step after re-checking omega_max at the deformed state; each solve
records its final dt and the number of such changes. The JSON's meta records the commit, a hash of
uncommitted tiknee edits and the CPU time other processes used (``tiknee.bench.env``).

Target (issue): AdaptiveDamping within 1.3 x the fixed optimum's steps, at every size.

Run: ``python scenarios/bench_damping.py [--quick] [--arch cpu|cuda] [--out output/bench_damping/]``;
``--quick`` runs n = 4 and 8 with a shorter golden-section search. Writes ``bench_damping.json``.
"""

from __future__ import annotations

import os

# Before NumPy loads OpenBLAS: its threads turn each small np.linalg.norm of the solver's checks into
# milliseconds when the two cores are busy (measured 0.9-8 ms instead of 4 us for 15k entries).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse.linalg as spla  # noqa: E402
import taichi as ti  # noqa: E402

from tiknee.bench.env import OtherLoad, code_version  # noqa: E402
from tiknee.runtime import init_taichi  # noqa: E402
from tiknee.materials import StVenantKirchhoff  # noqa: E402
from tiknee.mesh import box_hex  # noqa: E402
from tiknee.solver import (AdaptiveDamping, DivergenceError, FixedDamping, FixedDofs, KineticDamping,  # noqa: E402
                           LoadStep, Model, NotConvergedError, Solver)
from tiknee.verify.linear_reference import isotropic_voigt, lumped_mass, stiffness_matrix  # noqa: E402

EDGE_MM = 10.0
E_MPA, NU, DENSITY = 10.0, 0.3, 1e-9
TRACTION_MPA = np.array([0.0, 0.0, -0.05])
RAMP_STEPS = 50
TOL_FORCE = 1e-6
TOL_DISP = 1e-6
CHECK_EVERY = 10
SIZES = (4, 8, 16)
QUICK_SIZES = (4, 8)
BRACKET = 2.0  # factor between bracketing evaluations of c
GOLDEN_ITERS = 10
QUICK_GOLDEN_ITERS = 6
SEARCH_CAP = 4.0  # candidates stop at this multiple of the theory value's steps
SCHEME_CAP = 50.0  # adaptive and kinetic stop at this multiple
TARGET_RATIO = 1.3
N_MODES = 12  # lowest modes searched for the first one the load excites
MIN_PARTICIPATION = 1e-6
INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0


def material() -> StVenantKirchhoff:
    return StVenantKirchhoff(E=E_MPA, nu=NU, density=DENSITY)


def build(n: int = 4):
    """The cube model with n elements per edge and the load step's Control (Taichi initialised by the caller)."""
    mesh = box_hex((n, n, n), (EDGE_MM, EDGE_MM, EDGE_MM))
    model = Model.from_mesh(mesh, {"block": material()}, fixed=[FixedDofs("zmin")])
    ctrl = model.control().add_traction(mesh.surfaces["zmax"], mesh.nodes, TRACTION_MPA)
    return model, ctrl


def load_step(ctrl, max_steps: int) -> LoadStep:
    return LoadStep("load", ctrl, ramp_steps=RAMP_STEPS, max_steps=int(max_steps), tol_force=TOL_FORCE,
                    tol_disp=TOL_DISP, check_every=CHECK_EVERY)


def frequencies(model, ctrl, n_modes: int = N_MODES) -> dict:
    """Circular frequencies (rad/s) of the free DOFs from the linear reference K and lumped M.

    omega_min, omega_max: the extreme ones; omega_load: the lowest of the ``n_modes`` lowest modes
    that the load excites (participation |phi . M^-1/2 f| / |M^-1/2 f| above ``MIN_PARTICIPATION``;
    by symmetry the pressure on the cube excites no sway or torsion mode), None if none does.
    """
    mesh = model.mesh
    nodes, conn = np.asarray(mesh.nodes, float), np.asarray(mesh.blocks["block"].conn)
    K = stiffness_matrix(nodes, [("hexahedron", conn, isotropic_voigt(E_MPA, NU))])
    m = lumped_mass(nodes, [("hexahedron", conn, DENSITY)])
    free = np.ones((len(nodes), 3), bool)
    free[mesh.node_sets["zmin"]] = False
    dofs = np.flatnonzero(free.ravel())
    d = 1.0 / np.sqrt(m[dofs // 3])
    A = K[dofs][:, dofs].multiply(d[:, None]).multiply(d[None, :]).tocsc()
    lam, phi = spla.eigsh(A, k=min(n_modes, len(dofs) - 1), sigma=0.0, which="LM")
    order = np.argsort(lam)
    lam, phi = lam[order], phi[:, order]
    g = d * ctrl.node_force.ravel()[dofs]
    part = np.abs(phi.T @ g) / np.linalg.norm(g)
    excited = np.flatnonzero(part > MIN_PARTICIPATION)
    hi = spla.eigsh(A, k=1, which="LA", return_eigenvectors=False, tol=1e-8)[0]
    return {"omega_min": float(np.sqrt(lam[0])), "omega_max": float(np.sqrt(hi)),
            "omega_load": float(np.sqrt(lam[excited[0]])) if excited.size else None,
            "load_mode_index": int(excited[0]) if excited.size else None,
            "lowest_omegas": np.sqrt(lam).tolist(), "participation": part.tolist()}


def solve(model, ctrl, damping, max_steps: int) -> dict:
    """One relaxation from rest; steps is None when it did not converge within max_steps (or diverged).

    dt_end / dt_changes record the solver's own time-step re-checks (a shorter step means more steps).
    """
    t0 = time.perf_counter()
    solver = Solver(model, damping)
    try:
        r = solver.solve_step(load_step(ctrl, max_steps))
    except (NotConvergedError, DivergenceError) as err:
        return {"steps": None, "error": type(err).__name__, "max_steps": int(max_steps),
                "dt_end": solver.dt, "dt_changes": len(getattr(solver, "dt_history", [])),
                "wall_s": time.perf_counter() - t0}
    return {"steps": r.n_steps, "residual": r.residual, "disp_change": r.disp_change, "final_c": r.damping_c,
            "u_top_mm": float(r.u[model.mesh.node_sets["zmax"], 2].mean()), "dt_end": solver.dt,
            "dt_changes": len(getattr(solver, "dt_history", [])), "wall_s": time.perf_counter() - t0}


def optimum_fixed(model, ctrl, c0: float, iters: int) -> tuple[float, dict, dict]:
    """Fixed c minimising steps: bracket on log c around c0, then golden-section on log c.

    Returns (c_best, its solve record, every evaluation's record sorted by c). Where several c
    give the fewest steps, c_best is the one nearest the middle of their range on log c.
    """
    first = solve(model, ctrl, FixedDamping(c0), 200_000)
    if first["steps"] is None:
        raise RuntimeError(f"FixedDamping(c = {c0:.4g} 1/s), the theory optimum, did not converge: {first}")
    evals: dict[float, dict] = {math.log(c0): {"c": c0, **first}}  # keyed by log c
    cap = SEARCH_CAP * first["steps"]

    def cost(x: float) -> float:
        if x not in evals:
            evals[x] = {"c": math.exp(x), **solve(model, ctrl, FixedDamping(math.exp(x)), cap)}
        s = evals[x]["steps"]
        return math.inf if s is None else float(s)

    # bracket: a < b < d (log c) with cost(b) <= cost(a), cost(d)
    step = math.log(BRACKET)
    b = math.log(c0)
    a, d = b - step, b + step
    for _ in range(8):
        fa, fb, fd = cost(a), cost(b), cost(d)
        if fb <= fa and fb <= fd:
            break
        if fa < fb:
            a, b, d = a - step, a, b
        else:
            a, b, d = b, d, d + step
    # golden-section on [a, d]
    x1, x2 = d - INV_PHI * (d - a), a + INV_PHI * (d - a)
    f1, f2 = cost(x1), cost(x2)
    for _ in range(iters):
        if f1 <= f2:
            d, x2, f2 = x2, x1, f1
            x1 = d - INV_PHI * (d - a)
            f1 = cost(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + INV_PHI * (d - a)
            f2 = cost(x2)
    ok = [r for r in evals.values() if r["steps"] is not None]
    fewest = min(r["steps"] for r in ok)
    tied = [r for r in ok if r["steps"] == fewest]
    # steps are flat over a range of c: keep the evaluated c nearest the plateau's middle (on log c)
    mid = 0.5 * (math.log(min(r["c"] for r in tied)) + math.log(max(r["c"] for r in tied)))
    best = min(tied, key=lambda r: abs(math.log(r["c"]) - mid))
    return best["c"], best, sorted(evals.values(), key=lambda r: r["c"])


def run_size(n: int, golden_iters: int) -> dict:
    t0 = time.perf_counter()
    model, ctrl = build(n)
    freq = frequencies(model, ctrl)
    w_min, w_max, w_load = freq["omega_min"], freq["omega_max"], freq["omega_load"]
    c0 = 2.0 * w_min
    c_opt, best, evals = optimum_fixed(model, ctrl, c0, golden_iters)
    cap = SCHEME_CAP * best["steps"]
    adaptive = solve(model, ctrl, AdaptiveDamping(), cap)
    kinetic = solve(model, ctrl, KineticDamping(), cap)

    def ratio(r, skip=0):
        return None if r["steps"] is None else (r["steps"] - skip) / (best["steps"] - skip)

    return {"n": n, "n_elem": model.n_elements, "n_nodes": model.n_nodes, "dt_s": model.dt,
            "omega_min": w_min, "omega_load": w_load, "omega_max_eigsh": w_max, "omega_max_model": model.omega_max,
            "omega_max_model_over_eigsh": model.omega_max / w_max, "modes": freq, "theory_c": c0,
            "theory_steps": next(r["steps"] for r in evals if r["c"] == c0),
            "fixed_opt_c": c_opt, "fixed_opt_c_over_theory": c_opt / c0,
            "fixed_opt_c_over_2_omega_load": c_opt / (2.0 * w_load) if w_load else None,
            "fixed_opt_c_range": [min(r["c"] for r in evals if r["steps"] == best["steps"]),
                                  max(r["c"] for r in evals if r["steps"] == best["steps"])],
            "fixed_opt": best, "adaptive": adaptive, "kinetic": kinetic,
            "ratio_adaptive": ratio(adaptive), "ratio_kinetic": ratio(kinetic),
            "ratio_adaptive_after_ramp": ratio(adaptive, RAMP_STEPS),
            "ratio_kinetic_after_ramp": ratio(kinetic, RAMP_STEPS),
            "adaptive_within_target": ratio(adaptive) is not None and ratio(adaptive) <= TARGET_RATIO,
            "fixed_evaluations": evals,
            "wall_s": time.perf_counter() - t0}


def fmt_steps(r: dict) -> str:
    return f">{r['max_steps']}" if r["steps"] is None else str(r["steps"])


def fmt_ratio(x) -> str:
    return "n.c." if x is None else f"{x:.2f}"


def table(rows: list[dict]) -> str:
    head = (f"{'n':>3s} {'elems':>5s} {'dt s':>9s} {'w_min':>9s} {'w_load':>9s} {'2w_min':>6s} "
            f"{'opt c':>9s} {'plateau of c':>19s} {'c/2w_min':>8s} {'c/2w_load':>9s} {'fixed':>6s} {'adapt':>6s} "
            f"{'kinetic':>7s} {'ad/opt':>6s} {'kin/opt':>7s} "
            f"{'ad/opt relax':>12s} {'kin/opt relax':>13s} {'wmax mdl/eig':>12s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        c_load = r["fixed_opt_c_over_2_omega_load"]
        lines.append(f"{r['n']:3d} {r['n_elem']:5d} {r['dt_s']:9.3g} {r['omega_min']:9.4g} "
                     f"{r['omega_load'] or float('nan'):9.4g} {r['theory_steps']:6d} {r['fixed_opt_c']:9.4g} "
                     f"{r['fixed_opt_c_range'][0]:9.4g}-{r['fixed_opt_c_range'][1]:<9.4g} "
                     f"{r['fixed_opt_c_over_theory']:8.2f} "
                     f"{c_load or float('nan'):9.2f} "
                     f"{fmt_steps(r['fixed_opt']):>6s} {fmt_steps(r['adaptive']):>6s} {fmt_steps(r['kinetic']):>7s} "
                     f"{fmt_ratio(r['ratio_adaptive']):>6s} {fmt_ratio(r['ratio_kinetic']):>7s} "
                     f"{fmt_ratio(r['ratio_adaptive_after_ramp']):>12s} "
                     f"{fmt_ratio(r['ratio_kinetic_after_ramp']):>13s} "
                     f"{r['omega_max_model_over_eigsh']:12.4f}")
    lines.append("")
    lines += ["w_min = lowest mode, w_load = lowest mode the load excites (rad/s); 2w_min = steps of "
              "FixedDamping(2 w_min), the theory value;",
              "opt c (1/s), fixed = the searched optimum and its steps, opt c in the middle of the plateau of c "
              "(evaluated) that gives those same fewest steps;",
              "ad/opt, kin/opt = steps relative to the optimum; 'relax' = the same with the "
              f"{RAMP_STEPS} ramp steps taken off both; >N = not converged in N steps;",
              "wmax mdl/eig = the model's power-iteration omega_max over eigsh's."]
    ok = all(r["adaptive_within_target"] for r in rows)
    lines.append(f"target: AdaptiveDamping within {TARGET_RATIO} x the fixed optimum at every size -> "
                 f"{'MET' if ok else 'NOT MET'} "
                 "(" + ", ".join(f"n={r['n']}: {fmt_ratio(r['ratio_adaptive'])}" for r in rows) + ")")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("output/bench_damping/"))
    ap.add_argument("--arch", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--quick", action="store_true", help="n = 4 and 8, shorter search (~1 min)")
    ap.add_argument("--sizes", type=int, nargs="+", default=None, help="elements per edge (default 4 8 16)")
    args = ap.parse_args(argv)
    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    iters = QUICK_GOLDEN_ITERS if args.quick else GOLDEN_ITERS
    args.out.mkdir(parents=True, exist_ok=True)
    init_taichi(args.arch, random_seed=0)
    t0 = time.perf_counter()
    load = OtherLoad()
    rows = []
    for n in sizes:
        row = run_size(n, iters)
        rows.append(row)
        print(f"n = {n}: fixed optimum c = {row['fixed_opt_c']:.4g} 1/s, {row['fixed_opt']['steps']} steps; adaptive "
              f"{fmt_steps(row['adaptive'])}, kinetic {fmt_steps(row['kinetic'])} "
              f"({len(row['fixed_evaluations'])} fixed-c solves, {row['wall_s']:.0f} s)", flush=True)
    meta = {"code": code_version(), "other_load": load.report(), "arch": args.arch,
            "arch_used": str(ti.lang.impl.current_cfg().arch), "quick": args.quick,
            "sizes": list(sizes), "golden_iters": iters,
            "edge_mm": EDGE_MM, "E_MPa": E_MPA, "nu": NU, "density": DENSITY, "traction_MPa": TRACTION_MPA.tolist(),
            "ramp_steps": RAMP_STEPS, "tol_force": TOL_FORCE, "tol_disp": TOL_DISP, "check_every": CHECK_EVERY,
            "target_ratio": TARGET_RATIO,
            "wall_s": time.perf_counter() - t0}
    path = args.out / "bench_damping.json"
    path.write_text(json.dumps({"meta": meta, "sizes": rows}, indent=1))
    print()
    print(table(rows))
    print(f"\nwrote {path} ({meta['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
