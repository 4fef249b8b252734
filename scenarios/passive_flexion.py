"""Passive flexion of the parametric knee, full extension to 65 degrees, under a small axial load.

Physics: the main job's knee (:mod:`scenarios.mootanah2014`) built at full extension, with the
femoral cartilage extended posteriorly so that it covers the contact as it rolls back. The femur
is fixed; the tibia's flexion (its rotation about the femoral medio-lateral axis, through the
knee centre) is prescribed from 0 to 65 degrees in 5 degree steps, each from the previous
equilibrium, while its other five degrees of freedom are free under a small compressive axial
load (default 20 N; the robot's "minimum load path" of the paper's first tuning stage, Mootanah
et al. 2014, "Ligament tuning"). Ligament moduli are the 0 N m values of Table 4 (the paper's
per-angle tuned moduli, its Figure 9, are given only as a plot). Reported per angle: the six
Grood-Suntay kinematics, the compartment forces and the ligament forces.

Output: OUT/passive_flexion.json, OUT/passive_flexion.md and OUT/passive_flexion.png.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ANGLES = tuple(float(a) for a in range(0, 70, 5))


def build(element_size: float = 2.0, angles=ANGLES, axial_n: float = 20.0):
    """Model and states (Taichi must be initialised): (knee, list of (angle_deg, Control))."""
    from tiknee.geometry.knee import KneeGeometry
    from tiknee.geometry.knee_mesh import KneeMeshSettings, build_knee_mesh
    from tiknee.knee.model import KneeModel, KneeModelSettings

    geom = KneeGeometry(flexion_deg=0.0, femoral_cartilage_extra_posterior_deg=max(angles) + 10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        km = build_knee_mesh(geom, KneeMeshSettings(element_size=element_size))
    knee = KneeModel(km, KneeModelSettings(tuned_ligaments=False))
    knee.set_ligament_moduli(0.0)
    states = []
    for a in angles:
        # knee flexion turns the distal tibia posteriorly: a negative rotation about +x (medial)
        # and the axial load follows the flexed tibia's long axis, R_x(-a) (0, 0, 1)
        t = np.radians(a)
        ctrl = knee.model.control().set_body_load("tibia", force=axial_n * np.array([0.0, np.sin(t), np.cos(t)]))
        ctrl = ctrl.prescribe_body("tibia", 3, -t)
        states.append((a, ctrl))
    return knee, states


def run(knee, states, tol_force: float = 5e-3, tol_disp: float = 1e-2, max_steps: int = 40_000) -> list[dict]:
    from tiknee.conventions import MEDIAL_AXIS
    from tiknee.knee.model import LIGAMENTS
    from tiknee.post.compartments import medial_weight
    from tiknee.solver import LoadStep, NotConvergedError, Solver

    solver = Solver(knee.model)
    rows = []
    for a, ctrl in states:
        try:
            res = solver.solve_step(LoadStep(f"flexion {a:g} deg", ctrl, ramp_steps=600, max_steps=max_steps,
                                             tol_force=tol_force, tol_disp=tol_disp))
        except NotConvergedError as err:  # keep the angles already solved; the caller reports where it stopped
            print(f"{a:5.1f} deg: {err}", flush=True)
            rows.append({"prescribed_flexion_deg": a, "failed": str(err)})
            break
        out = knee.outputs(solver, res)
        med = lat = 0.0
        for name, info in knee.passes_info().items():
            if info["tibial"]:  # the post-processor's split: the sagittal plane through the knee centre
                w = medial_weight(knee.km.mesh.nodes[info["slave_nodes"]], knee.knee_centre, MEDIAL_AXIS)
                fn = out["contact"][name]["fn"]
                med += float(np.sum(fn * w))
                lat += float(np.sum(fn * (1.0 - w)))
        kin = out["kinematics"]
        rows.append({"prescribed_flexion_deg": a, "flexion_deg": kin[0], "varus_deg": kin[1],
                     "internal_rotation_deg": kin[2], "medial_mm": kin[3], "anterior_mm": kin[4],
                     "distraction_mm": kin[5], "medial_force_N": med, "lateral_force_N": lat,
                     "ligament_force_N": {n: float(np.linalg.norm(f)) for n, f in zip(LIGAMENTS, out["ligament_force"])},
                     "steps": res.n_steps, "residual": res.residual, "wall_s": res.wall_s})
        print(f"{a:5.1f} deg: flexion {kin[0]:6.2f}, varus {kin[1]:+.2f}, internal {kin[2]:+.2f} deg; "
              f"medial {kin[3]:+.2f}, anterior {kin[4]:+.2f}, distraction {kin[5]:+.2f} mm; {res.n_steps} steps", flush=True)
    return [{k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in r.items()} for r in rows]


def plot(rows: list[dict], out_png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = [r["prescribed_flexion_deg"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for k in ("varus_deg", "internal_rotation_deg"):
        ax[0].plot(a, [r[k] for r in rows], marker="o", label=k.replace("_deg", ""))
    ax[0].set_xlabel("flexion (deg)"); ax[0].set_ylabel("rotation (deg)"); ax[0].legend(); ax[0].grid(alpha=0.3)
    for k in ("medial_mm", "anterior_mm", "distraction_mm"):
        ax[1].plot(a, [r[k] for r in rows], marker="o", label=k.replace("_mm", ""))
    ax[1].set_xlabel("flexion (deg)"); ax[1].set_ylabel("translation (mm)"); ax[1].legend(); ax[1].grid(alpha=0.3)
    fig.suptitle("Passive flexion: tibia relative to femur (Grood-Suntay)")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="output/passive_flexion")
    p.add_argument("--element-size", type=float, default=2.0)
    p.add_argument("--axial", type=float, default=20.0, help="axial load, N")
    p.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    args = p.parse_args(argv)
    from tiknee.cli import init_taichi

    init_taichi(args.backend)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    knee, states = build(args.element_size, ANGLES, args.axial)
    rows = run(knee, states)
    (out / "passive_flexion.json").write_text(json.dumps(rows, indent=2))
    failed = [r for r in rows if "failed" in r]
    rows = [r for r in rows if "failed" not in r]
    plot(rows, out / "passive_flexion.png")
    lines = ["# Passive flexion (0 to 65 deg)", "", f"Element size {args.element_size:g} mm, axial load {args.axial:g} N, "
             f"{time.perf_counter() - t:.0f} s.", "",
             "| prescribed | flexion | varus | internal rot. | medial mm | anterior mm | distraction mm | medial N | lateral N | steps |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['prescribed_flexion_deg']:g} | {r['flexion_deg']:.2f} | {r['varus_deg']:+.2f} | "
                     f"{r['internal_rotation_deg']:+.2f} | {r['medial_mm']:+.2f} | {r['anterior_mm']:+.2f} | "
                     f"{r['distraction_mm']:+.2f} | {r['medial_force_N']:.1f} | {r['lateral_force_N']:.1f} | {r['steps']} |")
    if failed:
        lines += ["", f"Stopped at {failed[0]['prescribed_flexion_deg']:g} deg: {failed[0]['failed']}"]
    (out / "passive_flexion.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
