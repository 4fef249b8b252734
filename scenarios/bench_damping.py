"""Dynamic-relaxation damping schemes: steps to converge for a loaded cube, against the best fixed damping.

Physics: a 10 mm cube of St Venant-Kirchhoff material (E = 10 MPa, nu = 0.3, density 1e-9
tonne/mm^3: round soft-tissue-like values, no source), meshed with n x n x n F-bar hexahedra
(n = 4, 8, 16), base ``zmin`` fixed in x, y, z, and a uniform dead traction of 0.05 MPa pressing
on ``zmax`` (-z), lumped by tributary area: about 0.5 % axial strain, so the response is nearly
linear. One load step, ramped over ``RAMP_STEPS`` = 50 increments so that the relaxation, not
the ramp, sets the count, then held until the solver's equilibrium test passes
(``tol_force`` = 1e-6 on the residual norm relative to the force scale, ``tol_disp`` = 1e-6 on the
displacement change over ``check_every`` = 10 increments relative to the largest displacement).
Every scheme runs at the model's time step (0.9 x 2 / omega_max) with the same LoadStep.

Schemes compared (``tiknee.solver.damping``): AdaptiveDamping (the default; c = 2 omega0 from a
Rayleigh quotient of the motion, Underwood 1983), KineticDamping (Cundall 1976; Topping and Khan
1996), and FixedDamping at the c that minimises the steps for that mesh. For mass-proportional
damping the lowest mode is critically damped at c = 2 omega_min and the slowest decay rate of all
modes is then largest, so the search starts from that theory value. omega_min (and omega_max, to
check the model's power iteration) come from ``scipy.sparse.linalg.eigsh`` on
M^-1/2 K M^-1/2 over the free DOFs, K and the lumped M from the independent small-strain reference
(``tiknee.verify.linear_reference.stiffness_matrix``, B-bar H8 = the F-bar element at small strain,
and ``lumped_mass``). The optimum is bracketed on log c by factors of ``BRACKET`` around the theory
value, then refined by golden-section search on log c; steps come in multiples of
``check_every``, so the function is piecewise constant and the smallest evaluated count is kept.
Candidates that need more than ``SEARCH_CAP`` x the theory value's steps are stopped (they cannot
be the optimum) and recorded as not converged.

Target (issue): AdaptiveDamping within 1.3 x the fixed optimum's steps, at every size.

Run: ``python scenarios/bench_damping.py [--quick] [--arch cpu|cuda] [--out output/bench_damping/]``;
``--quick`` runs n = 4 and 8 with a shorter golden-section search. Writes ``bench_damping.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla
import taichi as ti

from tiknee.materials import StVenantKirchhoff
from tiknee.mesh import box_hex
from tiknee.solver import (AdaptiveDamping, DivergenceError, FixedDamping, FixedDofs, KineticDamping, LoadStep,
                           Model, NotConvergedError, Solver)
from tiknee.verify.linear_reference import isotropic_voigt, lumped_mass, stiffness_matrix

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


def frequency_range(model) -> tuple[float, float]:
    """(omega_min, omega_max) rad/s of the free DOFs from the linear reference K and lumped M."""
    mesh = model.mesh
    nodes, conn = np.asarray(mesh.nodes, float), np.asarray(mesh.blocks["block"].conn)
    K = stiffness_matrix(nodes, [("hexahedron", conn, isotropic_voigt(E_MPA, NU))])
    m = lumped_mass(nodes, [("hexahedron", conn, DENSITY)])
    free = np.ones((len(nodes), 3), bool)
    free[mesh.node_sets["zmin"]] = False
    dofs = np.flatnonzero(free.ravel())
    d = 1.0 / np.sqrt(m[dofs // 3])
    A = K[dofs][:, dofs].multiply(d[:, None]).multiply(d[None, :]).tocsc()
    lo = spla.eigsh(A, k=1, sigma=0.0, which="LM", return_eigenvectors=False)[0]
    hi = spla.eigsh(A, k=1, which="LA", return_eigenvectors=False, tol=1e-8)[0]
    return float(np.sqrt(lo)), float(np.sqrt(hi))


def solve(model, ctrl, damping, max_steps: int) -> dict:
    """One relaxation from rest; steps is None when it did not converge within max_steps (or diverged)."""
    t0 = time.perf_counter()
    try:
        r = Solver(model, damping).solve_step(load_step(ctrl, max_steps))
    except (NotConvergedError, DivergenceError) as err:
        return {"steps": None, "error": type(err).__name__, "max_steps": int(max_steps),
                "wall_s": time.perf_counter() - t0}
    return {"steps": r.n_steps, "residual": r.residual, "disp_change": r.disp_change, "final_c": r.damping_c,
            "u_top_mm": float(r.u[model.mesh.node_sets["zmax"], 2].mean()), "wall_s": time.perf_counter() - t0}


def optimum_fixed(model, ctrl, c0: float, iters: int) -> tuple[float, dict, dict]:
    """Fixed c minimising steps: bracket on log c around c0, then golden-section on log c.

    Returns (c_best, its solve record, every evaluation's record sorted by c).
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
    best = min(ok, key=lambda r: (r["steps"], abs(math.log(r["c"] / c0))))
    return best["c"], best, sorted(evals.values(), key=lambda r: r["c"])


def run_size(n: int, golden_iters: int) -> dict:
    t0 = time.perf_counter()
    model, ctrl = build(n)
    w_min, w_max = frequency_range(model)
    c0 = 2.0 * w_min
    c_opt, best, evals = optimum_fixed(model, ctrl, c0, golden_iters)
    cap = SCHEME_CAP * best["steps"]
    adaptive = solve(model, ctrl, AdaptiveDamping(), cap)
    kinetic = solve(model, ctrl, KineticDamping(), cap)

    def ratio(r, skip=0):
        return None if r["steps"] is None else (r["steps"] - skip) / (best["steps"] - skip)

    return {"n": n, "n_elem": model.n_elements, "n_nodes": model.n_nodes, "dt_s": model.dt,
            "omega_min": w_min, "omega_max_eigsh": w_max, "omega_max_model": model.omega_max,
            "omega_max_model_over_eigsh": model.omega_max / w_max, "theory_c": c0,
            "theory_steps": next(r["steps"] for r in evals if r["c"] == c0),
            "fixed_opt_c": c_opt, "fixed_opt_c_over_theory": c_opt / c0,
            "fixed_opt": best, "adaptive": adaptive, "kinetic": kinetic,
            "ratio_adaptive": ratio(adaptive), "ratio_kinetic": ratio(kinetic),
            "ratio_adaptive_after_ramp": ratio(adaptive, RAMP_STEPS),
            "ratio_kinetic_after_ramp": ratio(kinetic, RAMP_STEPS),
            "adaptive_within_target": ratio(adaptive) is not None and ratio(adaptive) <= TARGET_RATIO,
            "fixed_evaluations": evals,
            "wall_s": time.perf_counter() - t0}


def fmt_steps(r: dict) -> str:
    return "n.c." if r["steps"] is None else str(r["steps"])


def fmt_ratio(x) -> str:
    return "n.c." if x is None else f"{x:.2f}"


def table(rows: list[dict]) -> str:
    head = (f"{'n':>3s} {'elems':>5s} {'dt s':>9s} {'w_min':>9s} {'2w_min':>9s} {'steps':>6s} {'opt c':>9s} "
            f"{'c/2w':>5s} {'fixed':>6s} {'adapt':>6s} {'kinetic':>7s} {'ad/opt':>6s} {'kin/opt':>7s} "
            f"{'ad/opt relax':>12s} {'kin/opt relax':>13s} {'wmax mdl/eig':>12s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['n']:3d} {r['n_elem']:5d} {r['dt_s']:9.3g} {r['omega_min']:9.4g} {r['theory_c']:9.4g} "
                     f"{r['theory_steps']:6d} {r['fixed_opt_c']:9.4g} {r['fixed_opt_c_over_theory']:5.2f} "
                     f"{fmt_steps(r['fixed_opt']):>6s} {fmt_steps(r['adaptive']):>6s} {fmt_steps(r['kinetic']):>7s} "
                     f"{fmt_ratio(r['ratio_adaptive']):>6s} {fmt_ratio(r['ratio_kinetic']):>7s} "
                     f"{fmt_ratio(r['ratio_adaptive_after_ramp']):>12s} {fmt_ratio(r['ratio_kinetic_after_ramp']):>13s} "
                     f"{r['omega_max_model_over_eigsh']:12.4f}")
    lines.append("")
    lines.append("columns: w_min, 2w_min in rad/s, 1/s; steps = FixedDamping(2 w_min) (theory); opt c, fixed = the "
                 "searched optimum; ad/opt, kin/opt = steps relative to it; 'relax' = the same with the "
                 f"{RAMP_STEPS} ramp steps taken off both; wmax mdl/eig = the model's power-iteration omega_max "
                 "over eigsh's")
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
    ti.init(arch=getattr(ti, args.arch), default_fp=ti.f64, random_seed=0, log_level=ti.WARN)
    t0 = time.perf_counter()
    rows = []
    for n in sizes:
        row = run_size(n, iters)
        rows.append(row)
        print(f"n = {n}: fixed optimum c = {row['fixed_opt_c']:.4g} 1/s, {row['fixed_opt']['steps']} steps; adaptive "
              f"{fmt_steps(row['adaptive'])}, kinetic {fmt_steps(row['kinetic'])} "
              f"({len(row['fixed_evaluations'])} fixed-c solves, {row['wall_s']:.0f} s)", flush=True)
    meta = {"arch": args.arch, "quick": args.quick, "sizes": list(sizes), "golden_iters": iters,
            "edge_mm": EDGE_MM, "E_MPa": E_MPA, "nu": NU, "density": DENSITY, "traction_MPa": TRACTION_MPA.tolist(),
            "ramp_steps": RAMP_STEPS, "tol_force": TOL_FORCE, "tol_disp": TOL_DISP, "check_every": CHECK_EVERY,
            "target_ratio": TARGET_RATIO, "load_average_1min": os.getloadavg()[0],
            "wall_s": time.perf_counter() - t0}
    path = args.out / "bench_damping.json"
    path.write_text(json.dumps({"meta": meta, "sizes": rows}, indent=1))
    print()
    print(table(rows))
    print(f"\nwrote {path} ({meta['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
