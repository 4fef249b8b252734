"""Benchmark: each contact pass of the knee, with its active sets against every master triangle
and node updated, in one process.

The knee (default 1 mm mesh) is relaxed to 0 N m and then to +10 N m (past lift-off). Each
pass's update (:meth:`tiknee.solver.contact.ContactPass.update`) is then timed at that state,
200 calls a repetition, alternating between the pass's own active sets (the master triangles and
nodes around its slaves' candidates) and every master triangle and node, 5 repetitions each; the
fastest repetition counts. Both give the same forces bit for bit (tests/test_contact.py); only
the work differs. Then each kernel of the update alone, the same way. Writes
output/bench_contact_knee/bench_contact_knee.json.

Run: python scenarios/bench_contact_knee.py [--element-size 1] [--out output/bench_contact_knee]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time


def _best_ms(ti, fn, calls: int = 200, reps: int = 5) -> float:
    fn()
    ti.sync()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        ti.sync()
        best = min(best, (time.perf_counter() - t0) / calls * 1e3)
    return best


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--element-size", type=float, default=1.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reach", type=float, default=None,
                    help="each slave's candidate reach as search + REACH margins (default: the passes' own)")
    ap.add_argument("--out", default="output/bench_contact_knee")
    args = ap.parse_args(argv)
    from tiknee.runtime import init_taichi

    init_taichi("cpu", "f64", cpu_max_num_threads=args.threads)
    import numpy as np
    import taichi as ti

    from tiknee.knee import sweep
    from tiknee.knee.scenario import SweepScenario
    from tiknee.solver import KineticDamping, Solver
    from tiknee.solver import contact as C
    from tiknee.solver.types import int_array

    scenario = SweepScenario(element_size=args.element_size, moments_nm=(0.0, 10.0))
    knee = sweep.build(scenario)
    m = knee.model
    if args.reach is not None:
        for cp in m.contacts:
            cp.reach = cp.search + args.reach * cp.margin
    solver = Solver(m, damping=KineticDamping())
    for spec in sweep.sweep_states(knee, scenario):
        solver.solve_step(spec.load_step())
    s, dt = solver.state, solver.dt
    X, u, v = m.node_X, s.node_u, s.node_v
    out = {"element_size_mm": args.element_size, "state": "+10 N m", "reach_margins": args.reach, "passes": {}}
    for cp, cs in zip(m.contacts, s.contacts):
        ser = cp._serial

        def update():
            cp.update(cs, X, m.nodes_np, u, v, m.node_mass, dt, s.slot_f, m.node_minv)

        cs.invalidate_grid()
        update()  # a grid built at this state: no rebuild while timing (u stays as it is)
        builds = cs.n_builds
        own = (cs.act_node, cs.act_tri, cs.n_active)
        every = (int_array(np.arange(cp.n_master)), int_array(np.arange(cp.n_tri)), (cp.n_master, cp.n_tri))

        times = {"active": [], "every": []}
        for _ in range(5):
            for name, sets in (("active", own), ("every", every)):
                cs.act_node, cs.act_tri, cs.n_active = sets
                times[name].append(_best_ms(ti, update, reps=1))
        cs.act_node, cs.act_tri, cs.n_active = own
        assert cs.n_builds == builds, "the grid was rebuilt while timing"
        kernels = {
            "staleness check": lambda: C._max_moved(cp.cn, u, cs.u_build, cs.moved),
            "triangle geometry": lambda: C._triangle_geometry(cs.act_tri, cp.tri, X, u, cs.tri_x, cs.tri_sphere,
                                                              ser["tri"]),
            "corner normals": lambda: C._corner_normals(cs.act_node, cp.mn_start, cp.mn_adj, cs.tri_x, cs.tri_cn,
                                                        1 if cp.spec.smooth_normals else 0, ser["master"]),
            "narrow phase": lambda: C._narrow_phase(
                cp.sl_node, X, u, v, m.node_mass, m.node_minv, cp.tri, cs.tri_x, cs.tri_cn, cs.tri_sphere,
                cs.sl_start, cs.sl_items, cp.search, cp.extension, cp.tri_edge,
                cp.gain * cp.spec.multiplier_step / (dt * dt), cp.gain * cp.spec.penalty / (dt * dt),
                cp.spec.damping, cs.mult, cs.fn, cs.gap, cs.facet, cs.w, cs.n, s.slot_f, cp.slot_offset,
                ser["slave"]),
            "buckets": lambda: (C._bucket(cs.facet, cs.tri_count, cs.tri_start, cs.bucket, ser["bucket"]),
                                C._sort_lists(cs.tri_start, cs.bucket, ser["bucket"])),
            "master reactions": lambda: C._master_reactions(
                cs.act_node, cp.mn_start, cp.mn_adj, cs.tri_start, cs.bucket, cs.fn, cs.w, cs.n, s.slot_f,
                cp.slot_offset + cp.n_slave, ser["master"]),
        }
        # the triangles of each slave's grid cell: the candidates before the lists
        x = m.nodes_np[cp.slave_nodes] + u.to_numpy()[cp.slave_nodes]
        nx, ny, nz = cs.grid_dims
        c = np.clip(np.floor((x - cs.grid_origin) / cs.grid_h).astype(int), 0, np.array([nx, ny, nz]) - 1)
        start = cs.cell_start.to_numpy()
        cell = (c[:, 0] * ny + c[:, 1]) * nz + c[:, 2]
        row = {"cell_triangles_per_slave": float(np.mean(start[cell + 1] - start[cell])), "slaves": cp.n_slave,
               "master_triangles": cp.n_tri, "master_nodes": cp.n_master,
               "active_nodes": cs.n_active[0], "active_triangles": cs.n_active[1],
               "candidates_per_slave": float(cs.sl_start.to_numpy()[-1]) / max(cp.n_slave, 1),
               "update_ms_active": min(times["active"]), "update_ms_every": min(times["every"]),
               "kernel_ms": {k: _best_ms(ti, fn, reps=3) for k, fn in kernels.items()}}
        out["passes"][cp.name] = row
        print(f"{cp.name:24s} update {row['update_ms_active']:.3f} ms (every triangle and node: "
              f"{row['update_ms_every']:.3f}); active {row['active_nodes']} / {cp.n_master} nodes, "
              f"{row['active_triangles']} / {cp.n_tri} triangles; {row['candidates_per_slave']:.1f} candidates "
              f"a slave against {row['cell_triangles_per_slave']:.1f} in its grid cell")
        print("    " + ", ".join(f"{k} {t:.3f}" for k, t in row["kernel_ms"].items()))
    path = pathlib.Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "bench_contact_knee.json").write_text(json.dumps(out, indent=2))
    print(f"wrote {path / 'bench_contact_knee.json'}")
    return out


if __name__ == "__main__":
    main()
