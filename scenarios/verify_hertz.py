"""Verification scenario: a rigid sphere pressed on an elastic block (Hertz) or on a bonded thin layer.

Physics: a rigid sphere, R = 20 mm, pressed by F = 100 N on a small-strain linear elastic block
(E = 25 MPa, nu = 0.3; geometrically linear, as Hertz's theory is), frictionless contact. Hertz (Johnson 1985,
Contact Mechanics, Eq. 4.22): E* = E / (1 - nu^2), a = (3 F R / (4 E*))^(1/3), p0 = 3 F / (2 pi a^2); for these values
a = 3.79 mm, p0 = 3.32 MPa. The block is a quarter model (symmetry planes x = 0 and y = 0)
30 mm x 30 mm x 30 mm (about 8 a; the half-space is approximated), bottom fixed in z, meshed with
hexahedra of h_min = 0.25 mm under the contact, graded by 1.2 outwards; mass scaling lifts the
time step of the small elements (the quasi-static answer does not depend on the mass).
The sphere is a rigid cap of hexahedra (its lower surface is the master surface), free in z only,
loaded through its reference node by F / 4.

Thin layer (``--layer``): the same sphere on a 2 mm layer (nu = 0.3) bonded to a rigid base (bottom
fixed in x, y, z). Winkler/thin-layer theory gives M = E(1-nu)/((1+nu)(1-2nu)) = 33.65 MPa,
p0 = 5.17 MPa, indentation 0.308 mm; an axisymmetric finite-element reference gave 5.09 MPa and
0.309 mm, and a contact radius of about 3.2 mm (Winkler's 3.51 mm overestimates it).

Contact radius: from the nodal pressures, fitting p^2 = p0^2 (1 - r^2 / a^2) on the nodes in contact
(the Hertz profile; exact for Hertz, a fit for the layer). Peak pressure: the largest nodal pressure
(force over tributary area). Run: python scenarios/verify_hertz.py [--layer] --out output/verify_hertz
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

from tiknee.verify.analytic import hertz_sphere_on_half_space

R, FORCE, E, NU = 20.0, 100.0, 25.0, 0.3
GAP = 1e-3  # mm, the sphere's surface above the block or layer at the start


def hertz() -> dict:
    """Hertz's contact radius, peak pressure and approach for this sphere and block."""
    return hertz_sphere_on_half_space(FORCE, R, E, NU)


def setup(h_min: float = 0.25, size: float = 30.0, layer: float | None = None, growth: float = 1.2,
          nu: float = NU, law: str = "linear", formulation: str = "h8") -> dict:
    """The quarter model's pieces, as :meth:`tiknee.solver.Model.from_mesh` takes them (mesh,
    materials, fixed, bodies, contacts, formulations): layer is its thickness in mm, or None for the block; law
    "linear" (small strain, Hertz's theory) or "svk" (St Venant-Kirchhoff, FEBio's isotropic
    elastic, for side-by-side runs); the layer's hexahedra "h8" (F-bar) or "h8r" (uniform strain
    with hourglass control)."""
    from tiknee.materials import LinearElastic, StVenantKirchhoff
    from tiknee.mesh import Mesh, graded_axis, grid_hex, join_meshes
    from tiknee.solver import ContactPair, FixedDofs, RigidBody

    fine = 1.6 * hertz()["a"]
    xs = graded_axis(size, h_min, growth, fine)
    if layer is None:
        zs = -graded_axis(size, h_min, growth, 0.0)[::-1]
    else:
        zs = np.linspace(-layer, 0.0, max(int(round(layer / h_min)), 4) + 1)
        xs = graded_axis(size / 2, h_min, growth, fine)
    block = grid_hex(xs, xs, zs, part="block")
    cap_x = np.arange(0.0, fine + 1.5 + 1e-9, h_min)
    cap = grid_hex(cap_x, cap_x, np.array([0.0, 1.0]), part="sphere")
    cx = cap.nodes
    r2 = cx[:, 0] ** 2 + cx[:, 1] ** 2
    z = GAP + R - np.sqrt(R * R - r2) + cx[:, 2]  # sphere surface just above the block
    cap = Mesh(np.column_stack([cx[:, 0], cx[:, 1], z]), cap.blocks, cap.node_sets, cap.surfaces)
    mesh = join_meshes({"block": block, "sphere": cap})  # parts block and sphere, sets block_xmin, ...
    if law not in ("linear", "svk"):
        raise ValueError(f"law = {law!r}: expected 'linear' or 'svk'")
    # Hertz is linear theory (tiknee.materials.linear_elastic); St Venant-Kirchhoff is FEBio's law
    mat = (LinearElastic if law == "linear" else StVenantKirchhoff)(E, nu, 1e-9)
    bottom = (0, 1, 2) if layer is not None else (2,)
    fixed = [FixedDofs("block_xmin", (0,)), FixedDofs("block_ymin", (1,)), FixedDofs("block_zmin", bottom)]
    body = RigidBody("sphere", part="sphere", ref_point=(0.0, 0.0, R + GAP), fixed_dofs=(0, 1, 3, 4, 5))
    contact = ContactPair("indent", slave="block_zmax", master="sphere_zmin")
    return {"mesh": mesh, "materials": {"block": mat, "sphere": mat}, "fixed": fixed, "bodies": [body],
            "contacts": [contact], "formulations": {"block": formulation}}


def build(h_min: float = 0.25, size: float = 30.0, layer: float | None = None, growth: float = 1.2,
          tol: float = 1e-4, nu: float = NU, law: str = "linear", formulation: str = "h8"):
    """Mesh, model and the load step of the quarter model (:func:`setup`'s arguments)."""
    from tiknee.solver import LoadStep, Model

    parts = setup(h_min, size, layer, growth, nu, law, formulation)
    mesh = parts.pop("mesh")
    model = Model.from_mesh(mesh, parts.pop("materials"), **parts, dt_target_factor=6.0)
    ctrl = model.control().set_body_load("sphere", force=(0.0, 0.0, -FORCE / 4.0))
    step = LoadStep("press", ctrl, ramp_steps=1000, tol_force=tol, tol_disp=tol, max_steps=200_000)
    return mesh, model, step


def contact_radius(mesh, result) -> float:
    """a from a least-squares fit of p^2 = p0^2 (1 - r^2/a^2) on the nodes in contact."""
    c = result.contact["indent"]
    x = mesh.nodes[c["slave_nodes"]]
    r2 = x[:, 0] ** 2 + x[:, 1] ** 2
    on = c["status"] & (c["pressure"] > 0.05 * c["peak_pressure"])
    slope, intercept = np.polyfit(r2[on], c["pressure"][on] ** 2, 1)
    return float(np.sqrt(-intercept / slope))


def run(layer: float | None = None, h_min: float = 0.25, nu: float = NU, law: str = "linear",
        formulation: str = "h8") -> dict:
    from tiknee.solver import Solver

    t0 = time.perf_counter()
    mesh, model, step = build(h_min=h_min, layer=layer, nu=nu, law=law, formulation=formulation)
    t_build = time.perf_counter() - t0
    res = Solver(model).solve_step(step)
    c = res.contact["indent"]
    out = {"elements": mesh.n_elements, "steps": res.n_steps, "wall_s": time.perf_counter() - t0, "build_s": t_build,
           "nu": nu, "law": law, "formulation": formulation,
           "peak_pressure": c["peak_pressure"], "peak_at": c["peak_location"].tolist(),
           "contact_radius": contact_radius(mesh, res), "total_force": -4.0 * float(c["total_force"][2]),
           "indentation": float(-res.body["u"][0, 2] - GAP), "max_penetration": float(-c["gap"].min()),
           "grid_builds": c["grid_builds"], "dt": res.dt}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="output/verify_hertz")
    ap.add_argument("--layer", action="store_true", help="the 2 mm bonded layer instead of the thick block")
    ap.add_argument("--h-min", type=float, default=0.5,
                    help="element size under the contact, mm (0.5: about 2 minutes here; 0.25: over 15)")
    ap.add_argument("--nu", type=float, default=NU,
                    help=f"Poisson's ratio (default {NU}: the references hold only for it and the linear law)")
    ap.add_argument("--law", default="linear", choices=["linear", "svk"],
                    help="small-strain linear elastic (Hertz's theory) or St Venant-Kirchhoff (FEBio's "
                         "isotropic elastic)")
    ap.add_argument("--formulation", default="h8", choices=["h8", "h8r"], help="the block's hexahedra")
    ap.add_argument("--arch", default="cpu", choices=["cpu", "cuda"])
    args = ap.parse_args(argv)
    from tiknee.runtime import init_taichi

    init_taichi(args.arch)
    out = run(layer=2.0 if args.layer else None, h_min=args.h_min, nu=args.nu, law=args.law,
              formulation=args.formulation)
    if args.nu == NU and args.law == "linear":
        out["reference"] = ({"p0": 5.17, "p0_fe": 5.09, "indentation": 0.308, "a_fe": 3.2} if args.layer
                            else hertz())
    print(json.dumps(out, indent=2))
    path = pathlib.Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / ("layer.json" if args.layer else "hertz.json")).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
