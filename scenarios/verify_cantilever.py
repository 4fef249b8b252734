"""Verification scenario: an end-loaded cantilever against Timoshenko beam theory, under refinement.

Physics: a straight beam, length L = 10 mm, square section b = h = 1 mm, St Venant-Kirchhoff
(E = 1000 MPa, nu = 0.3), tip shear P = 0.01 N (small strain: deflection about 0.04 mm, so
geometric nonlinearity is below 1e-5). Reference: Timoshenko's deflection
P L^3 / (3 E I) + P L / (k_s G A) with Cowper's (1966) k_s = 10(1+nu)/(12+11nu).

Boundary conditions: the beam is half of a simply supported beam of span 2L under a central load
2P. The root face is the symmetry plane (u_x = 0) carrying the parabolic shear reaction -P, the
tip carries +P (parabolic, tau = 6P/h^3 (h^2/4 - y^2)), and two further DOFs at the root remove
the remaining rigid motions. This has Timoshenko's solution without the stress singularity of a
fully clamped 3D root, which would hold the convergence rate near h^0.75.
Deflection: the load-weighted mean f.u / P. Mesh: H8 (F-bar), m elements across, 10 m along.

Run: python scenarios/verify_cantilever.py --out output/verify_cantilever [--sizes 2 3 4 6]
Writes results.json, a table on stdout and the finest deformed mesh as cantilever.vtu.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np


def build(m: int, P: float = 0.01, L: float = 10.0, E: float = 1000.0, nu: float = 0.3):
    """Mesh, model and Control of the cantilever with m elements across the section."""
    from tiknee.materials import StVenantKirchhoff
    from tiknee.mesh import box_hex
    from tiknee.solver import FixedDofs, Model

    if m < 2:
        raise ValueError(f"build: m = {m}; expected m >= 2 (the parabolic shear vanishes on a 1-element section)")
    mesh = box_hex((int(round(L * m)), m, m), (L, 1.0, 1.0))
    root = mesh.node_sets["xmin"]
    centre = root[np.argmin(np.linalg.norm(mesh.nodes[root] - [0.0, 0.5, 0.5], axis=1))]
    # u_z at a second root node, level with the centre but on the edge, stops the rotation about
    # the beam axis without restraining the shear (y) deformation of the root face
    level = root[np.isclose(mesh.nodes[root, 2], mesh.nodes[centre, 2]) & (root != centre)]
    edge = level[np.argmax(np.abs(mesh.nodes[level, 1] - mesh.nodes[centre, 1]))]
    fixed = [FixedDofs("xmin", (0,)), FixedDofs(np.array([centre]), (1, 2)), FixedDofs(np.array([edge]), (2,))]
    model = Model.from_mesh(mesh, {"block": StVenantKirchhoff(E, nu, 1e-9)}, fixed=fixed)
    ctrl = model.control()
    for name, sign in (("xmin", -1.0), ("xmax", 1.0)):
        surf = mesh.surfaces[name]
        ids = surf.nodes
        y = mesh.nodes[ids, 1] - 0.5
        f = 6.0 * P * (0.25 - y ** 2) * surf.node_areas(mesh.nodes)
        ctrl.node_force[ids, 1] += sign * P * f / f.sum()  # exactly P after lumping
    return mesh, model, ctrl


def deflection(m: int, tol: float = 1e-8, **kw) -> tuple[float, object, object]:
    """Load-weighted deflection (mm) of the relaxed cantilever, its StepResult and mesh."""
    from tiknee.solver import LoadStep, Solver

    mesh, model, ctrl = build(m, **kw)
    P = kw.get("P", 0.01)
    res = Solver(model).solve_step(LoadStep("tip load", ctrl, ramp_steps=200, tol_force=tol, tol_disp=tol,
                                            max_steps=1_000_000))
    return float(np.sum(ctrl.node_force * res.u) / P), res, mesh  # f.u = P (u_tip - u_root)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="output/verify_cantilever")
    ap.add_argument("--sizes", type=int, nargs="+", default=[2, 3, 4, 6])
    ap.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--no-init", action="store_true", help="Taichi is already initialised (tests)")
    args = ap.parse_args(argv)
    if not args.no_init:
        from tiknee.runtime import init_taichi

        init_taichi(args.arch)
    from tiknee.verify.linear_reference import timoshenko_cantilever_tip_deflection

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    exact = timoshenko_cantilever_tip_deflection(0.01, 10.0, 1000.0, 0.3, 1.0, 1.0)
    rows = []
    print(f"{'m':>3} {'elements':>9} {'steps':>8} {'wall s':>7} {'deflection mm':>14} {'error %':>8}")
    for m in args.sizes:
        t0 = time.perf_counter()
        d, res, mesh = deflection(m)
        rows.append({"m": m, "h": 1.0 / m, "elements": int(mesh.n_elements), "steps": res.n_steps,
                     "wall_s": time.perf_counter() - t0, "deflection": d, "error": abs(d - exact) / exact})
        r = rows[-1]
        print(f"{m:>3} {r['elements']:>9} {r['steps']:>8} {r['wall_s']:>7.1f} {d:>14.6e} {100 * r['error']:>8.3f}")
    rate = (float(np.polyfit(np.log([r["h"] for r in rows]), np.log([r["error"] for r in rows]), 1)[0])
            if len(rows) > 1 else None)
    print(f"Timoshenko {exact:.6e} mm; fitted convergence rate {rate}")
    import meshio
    m_out = mesh.to_meshio()
    m_out.point_data["displacement"] = res.u
    meshio.write(out / "cantilever.vtu", m_out)
    result = {"timoshenko": exact, "rows": rows, "rate": rate}
    (out / "results.json").write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
