"""Benchmark: contact detection and forces against the element update, per increment.

Problem: a slab of 99 x 99 x 2 cells split into T4 (117,612 tetrahedra, St Venant-Kirchhoff,
E = 10 MPa, nu = 0.3) whose top face (10,000 nodes) is the slave surface of a contact with a rigid
plate (a 20 x 20 hexahedral plate, its lower face the master surface) pressed 1 % into it. After
relaxing to contact, the script times, per increment, the element update (force kernel and the
deterministic nodal gather) and the contact update (narrow phase, multipliers, buckets, master
reactions, and the broad-phase rebuild check), each the median of repeated calls after ti.sync().
The issue's target: contact at most half the element update. Writes output/bench_contact/bench_contact.json.

Run: python scenarios/bench_contact.py [--arch cpu|cuda] [--out output/bench_contact]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np


def build(n: int = 99, layers: int = 2):
    from tiknee.materials import StVenantKirchhoff
    from tiknee.mesh import box_hex, box_tet, join_meshes
    from tiknee.solver import ContactPair, FixedDofs, Model, RigidBody

    slab = box_tet((n, n, layers), (float(n), float(n), 2.0))
    plate = box_hex((20, 20, 1), (n + 2.0, n + 2.0, 1.0), origin=(-1.0, -1.0, 2.01))
    mesh = join_meshes({"slab": slab, "plate": plate})
    mat = StVenantKirchhoff(10.0, 0.3, 1e-9)
    model = Model.from_mesh(mesh, {"slab": mat, "plate": mat}, fixed=[FixedDofs("slab_zmin")],
                            bodies=[RigidBody("plate", part="plate", fixed_dofs=(0, 1, 2, 3, 4, 5))],
                            contacts=[ContactPair("press", slave="slab_zmax", master="plate_zmin")])
    return mesh, model


def _median_time(fn, reps: int) -> float:
    import taichi as ti
    fn()
    ti.sync()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ti.sync()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="output/bench_contact")
    ap.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--reps", type=int, default=50)
    args = ap.parse_args(argv)
    import taichi as ti
    from tiknee.runtime import init_taichi

    init_taichi(args.arch)
    from tiknee.solver import Solver
    from tiknee.solver.kernels import nodal_sum

    mesh, model = build()
    solver = Solver(model)
    ctrl = model.control().prescribe_body("plate", 2, -0.03)
    solver._control = ctrl
    solver.advance(400)  # the plate's motion ramps in the Control values; let contact form
    s = solver.state
    f = ti.Vector.ndarray(3, float, model.n_nodes)
    cp = model.contacts[0]

    cs = s.contacts[0]

    def elements():
        model.compute_internal_forces(s.node_u, s)
        nodal_sum(s.slot_f, model.adj_start, model.adj, f)

    def contact():
        cp.update(cs, model.node_X, model.nodes_np, s.node_u, s.node_v, model.node_mass, solver.dt, s.slot_f,
                  model.node_minv)

    t_el = _median_time(elements, args.reps)
    t_c = _median_time(contact, args.reps)
    builds_before = cs.n_builds
    out = {"elements": mesh.n_elements, "contact_nodes": cp.n_slave, "master_triangles": cp.n_tri,
           "in_contact": int((cs.fn.to_numpy() > 0).sum()), "element_update_s": t_el, "contact_update_s": t_c,
           "ratio": t_c / t_el, "target_ratio": 0.5, "met": t_c / t_el <= 0.5,
           "grid_builds_in_400_increments": builds_before, "arch": args.arch}
    print(json.dumps(out, indent=2))
    path = pathlib.Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "bench_contact.json").write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
