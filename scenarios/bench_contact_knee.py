"""Benchmark: each contact pass of the knee with its candidate lists and active sets, against
whole grid cells as candidates and every master triangle and node updated, in one process.

The knee (default 1 mm mesh) is relaxed to 0 N m and then to +10 N m (past lift-off). Each
pass's update (:meth:`tiknee.solver.contact.ContactPass.update`) is then timed at that state,
200 calls a repetition, 5 repetitions alternating between three ways: the pass as it runs
(candidate lists, active sets); each slave's whole grid cell as the cells were before the lists
(triangle boxes padded by search + margin) with every master triangle and node updated, the
work of the narrow phase before the lists; and the lists with every triangle and node updated.
The fastest repetition counts. All give the same forces (tests/test_contact.py); only the work
differs. Then each kernel of the update alone, the same way. Writes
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
    solver = Solver(m, damping=KineticDamping())
    for spec in sweep.sweep_states(knee, scenario):
        solver.solve_step(spec.load_step())
    s, dt = solver.state, solver.dt
    X, u, v = m.node_X, s.node_u, s.node_v
    out = {"element_size_mm": args.element_size, "state": "+10 N m", "passes": {}}
    for cp, cs in zip(m.contacts, s.contacts):
        ser = cp._serial

        def update():
            cp.update(cs, X, m.nodes_np, u, v, m.node_mass, dt, s.slot_f, m.node_minv)

        def built(cell_pad, reach):
            """Grid built at this state with these pads: the lists and active sets it gives."""
            cp.cell_pad, cp.reach = cell_pad, reach
            cs.invalidate_grid()
            update()
            cp.cell_pad = cp.reach = own_reach
            # sl_start is refilled in place at each build: a copy of it (the rest is new at each build)
            return int_array(cs.sl_start.to_numpy()), cs.sl_items, cs.act_node, cs.act_tri, cs.n_active

        own_reach = cp.reach
        # the cells as the narrow phase searched them before the lists (padded by search + margin)
        cells = built(cp.search + cp.margin, 1e30)
        lists = built(own_reach, own_reach)  # built last: the pass is left as it runs
        builds = cs.n_builds
        every = (int_array(np.arange(cp.n_master)), int_array(np.arange(cp.n_tri)), (cp.n_master, cp.n_tri))
        modes = {"lists, active sets": lists, "cells, every triangle": cells[:2] + every,
                 "lists, every triangle": lists[:2] + every}
        times = {k: [] for k in modes}
        for _ in range(5):  # alternating, no rebuild (u stays as it is)
            for name, sets in modes.items():
                cs.sl_start, cs.sl_items, cs.act_node, cs.act_tri, cs.n_active = sets
                times[name].append(_best_ms(ti, update, reps=1))
        cs.sl_start, cs.sl_items, cs.act_node, cs.act_tri, cs.n_active = lists
        assert cs.n_builds == builds, "the grid was rebuilt while timing"
        cell_items = float(cells[0].to_numpy()[-1]) / max(cp.n_slave, 1)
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
        row = {"cell_triangles_per_slave": cell_items, "slaves": cp.n_slave,
               "master_triangles": cp.n_tri, "master_nodes": cp.n_master,
               "active_nodes": cs.n_active[0], "active_triangles": cs.n_active[1],
               "candidates_per_slave": float(cs.sl_start.to_numpy()[-1]) / max(cp.n_slave, 1),
               "update_ms": {k: min(t) for k, t in times.items()},
               "kernel_ms": {k: _best_ms(ti, fn, reps=3) for k, fn in kernels.items()}}
        out["passes"][cp.name] = row
        print(f"{cp.name:24s} update: " + ", ".join(f"{k} {t:.3f} ms" for k, t in row["update_ms"].items()))
        print(f"    active {row['active_nodes']} / {cp.n_master} nodes, {row['active_triangles']} / {cp.n_tri} "
              f"triangles; {row['candidates_per_slave']:.1f} candidates a slave against {cell_items:.1f} in "
              "its cell before the lists")
        print("    " + ", ".join(f"{k} {t:.3f}" for k, t in row["kernel_ms"].items()))
    path = pathlib.Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "bench_contact_knee.json").write_text(json.dumps(out, indent=2))
    print(f"wrote {path / 'bench_contact_knee.json'}")
    return out


if __name__ == "__main__":
    main()
